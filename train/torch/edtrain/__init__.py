"""The PyTorch trainer's modules (train/torch/train.py): datasets and batches, objectives,
the network on the PyTorch peer's modules and its export to the engine's weights file."""
