"""Preprocessing: photos → packaged warp dataset, as a pipeline of cached stages, and the queue tasks."""
