"""Contracts between the parts: cameras, the dataset package format, wire messages.

No heavy imports here (numpy only): `ibr inspect` and the browser schema export must stay cheap.
"""
