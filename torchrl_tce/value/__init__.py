"""Value estimators of the episodic pipeline."""

from torchrl_tce.value.segment_advantage import ADVANTAGE_MODES, SegmentAdvantage

__all__ = ["ADVANTAGE_MODES", "SegmentAdvantage"]
