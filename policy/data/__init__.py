"""Data the learning side reads: demonstration stores and their versions."""
