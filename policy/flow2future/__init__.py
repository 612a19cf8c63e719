"""Flow2Future: from the last T_pred = 6 wrist frames, predict where K = 4 keypoints of the
moving object will be H steps ahead, and paint those flow vectors onto o(t) to give ô(t+H).

Modules: :mod:`.config` (the ``paper`` and ``cpu`` configurations), :mod:`.model` (encoder,
heatmap flow decoder, losses), :mod:`.correlation`, :mod:`.heatmap` (targets and weighted
K-means), :mod:`.paint`, :mod:`.predictor` (numpy in, pixels out), :mod:`.checkpoint`,
:mod:`.dataset` (stores to cached training windows, gripper overlay), :mod:`.metrics`, and the
commands :mod:`.train` and :mod:`.eval`.
"""
