"""lftorch: light-field frame translation in PyTorch (see shared/DESIGN.md)."""

from .frame import Frame, FrameError
from .translation import FrameTranslation, translate
from .depth_translation import DepthTranslation, depth_translate

__all__ = ["Frame", "FrameError", "FrameTranslation", "translate"]
__version__ = "0.1.0"
