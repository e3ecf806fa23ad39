"""tgm: TGM-VLA made runnable."""

__version__ = "0.1.0"
