"""Bundled data: the sample stereo pair (``sample/``)."""
