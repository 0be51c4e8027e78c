"""Perception: virtual RGB-D scanning of the cell, multi-view registration and grasp candidates.

Seed 001 §3.1 (``shared/seeds/001_3c3a64885f4bcf6f.txt``): the gripper arm's wrist RGB-D camera
is driven through 18 viewpoints, the views are merged by ICP (:mod:`perception.scan`), and a
GPD-style geometric detector proposes parallel-jaw grasps on the merged cloud, filtered for
reachability, score and spread (:mod:`perception.grasps`). :mod:`perception.camera` renders the camera arm's image and
simulates its 30 Hz pose tracker (seed 000 §III-E).

Imports: ``control`` and ``scenes`` only (never ``server`` or ``webui``).
"""
