"""Python side of mawm's embedded bridge (crates/mawm-py).

Environments return 64x64x3 uint8 frames (HWC, C-contiguous numpy arrays); the Rust side reads
them through the buffer protocol with one copy. Nothing here imports torch.
"""

from .registry import make, list_envs, protocol_versions  # noqa: F401
from .masks import Mog2Masker  # noqa: F401
from . import vector  # noqa: F401

__all__ = ["make", "list_envs", "protocol_versions", "Mog2Masker", "vector"]
