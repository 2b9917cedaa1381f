"""The paper's evaluations (section 5): singulation, grasping, segmentation.

``sag eval`` (:mod:`lab.evaluate`) is the command line; the logic lives here:
:mod:`.stats` (Wilson intervals), :mod:`.policies` (random / heuristic / a learner
checkpoint), :mod:`.parallel` (spawned worker processes with a progress bar),
:mod:`.singulation`, :mod:`.grasp`, :mod:`.segmentation` and :mod:`.output` (JSON,
Markdown tables, PNG plots).
"""
