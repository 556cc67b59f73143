"""Perception: voxelizer, encoder-decoder with occupancy memory, body/tool safety critics, training."""
