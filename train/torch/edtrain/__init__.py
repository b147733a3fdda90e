"""The PyTorch trainer's modules (train/torch/train.py): datasets and batches, objectives,
the network on the PyTorch peer's modules and its export to the engine's weights file."""

import sys
from pathlib import Path

# The PyTorch peer's modules (benches/peer/peer.py), not a copy of them.
sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benches" / "peer"))
import peer  # noqa: E402,F401
