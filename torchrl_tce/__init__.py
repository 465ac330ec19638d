"""torchrl_tce: temporally-correlated episodic RL (TCE) and its relatives as TorchRL components."""

__version__ = "0.1.0"
