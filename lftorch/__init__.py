"""lftorch: light-field frame translation in PyTorch.

The names below are imported on first use, so that ``lftorch.imagefile`` and ``lftorch.atomic`` (numpy and
OpenImageIO only) serve deployment scripts that have no torch.
"""

from importlib import import_module

__all__ = ["Frame", "FrameError", "FrameTranslation", "translate", "DepthTranslation", "depth_translate"]
__version__ = "0.1.0"
_HOME = {"Frame": "frame", "FrameError": "frame", "FrameTranslation": "translation", "translate": "translation",
         "DepthTranslation": "depth_translation", "depth_translate": "depth_translation"}


def __getattr__(name: str):
    if name in _HOME:
        value = getattr(import_module(f".{_HOME[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lftorch' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_HOME])
