"""TorchRL transforms of the episodic pipeline."""

from torchrl_tce.transforms.segments import SEGMENT_MODES, SegmentSampler

__all__ = ["SEGMENT_MODES", "SegmentSampler"]
