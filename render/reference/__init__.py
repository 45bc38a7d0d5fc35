"""The numpy/OpenCV reference backend of the "ours" modes (`ours`): raster (`raster`) and blend
(`blend`) mirror the GL passes rule for rule; the GL backend is tested against it."""
