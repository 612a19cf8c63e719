"""Whole-body controller side of legs_f2f: numpy, pinocchio and placo only; runs on the robot."""
