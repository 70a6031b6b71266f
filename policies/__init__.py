"""Trained gait-selection policies: the folder format (:mod:`policies.loader`) and the shipped
policy."""

from pathlib import Path

SHIPPED_NAME = "mixed-ppo"
"""The shipped gait selector: the best-validated seed of the benchmark's learned arm
(``make evaluate-selector`` copies and exports it), what ``make demo``, the robustness
scenario's policy arm and the Rust runtime's tests run."""
SHIPPED_DIR = Path(__file__).resolve().parent / SHIPPED_NAME
"""Its folder: torch policy, ``NAME.safetensors``, ONNX, the parity record."""
