"""Data the learning side reads: demonstration stores (a zarr replay buffer in UMI's layout)
and their scene versions."""
