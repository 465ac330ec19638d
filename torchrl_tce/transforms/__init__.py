"""TorchRL transforms: the episodic pipeline's segment sampling, the step-based gSDE noise."""

from torchrl_tce.transforms.gsde_noise import PeriodicgSDENoise
from torchrl_tce.transforms.segments import SEGMENT_MODES, SegmentSampler

__all__ = ["SEGMENT_MODES", "PeriodicgSDENoise", "SegmentSampler"]
