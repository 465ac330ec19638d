"""The machine a run trains on, recorded with the training time spent on it: a run resumed
across machines of different speeds (or a sweep spread over them) has wall times that compare
only per machine. It is the learner's machine; Ray collectors elsewhere in a cluster are not
named."""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

#: the machine of training time from a checkpoint written before machines were recorded
UNRECORDED = "unrecorded"


def _cpu_name() -> str:
    fields = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    name = fields.get("model name") or platform.processor() or platform.machine() or "unknown CPU"
    if "cpu family" in fields and "model" in fields:  # e.g. "AMD EPYC" alone names several generations
        name += f" (family {fields['cpu family']}, model {fields['model']})"
    return name


def describe_machine(device: torch.device | str = "cpu") -> str:
    """``"AMD EPYC (family 23, model 1), 2 cores"``; with a CUDA device also its GPU."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    text = f"{_cpu_name()}, {cores} cores"
    device = torch.device(device)
    if device.type == "cuda" and torch.cuda.is_available():
        text += f", {torch.cuda.get_device_name(device)}"
    return text


def add_time(machines: list[dict], machine: str, seconds: float) -> None:
    """Adds ``seconds`` to ``machine``'s entry of ``machines`` (``{"machine", "train_seconds"}``
    dicts, one per machine in the order first used), appending it when new."""
    for entry in machines:
        if entry["machine"] == machine:
            entry["train_seconds"] += seconds
            return
    machines.append({"machine": machine, "train_seconds": seconds})


def summary(machines: list[dict]) -> str:
    """One line for a table: the machine, or each with its share of the training time."""
    if len(machines) <= 1:
        return machines[0]["machine"] if machines else ""
    total = sum(entry["train_seconds"] for entry in machines) or 1.0
    return "; ".join(f"{entry['machine']} ({entry['train_seconds'] / total:.0%})" for entry in machines)
