"""Perception: virtual RGB-D scanning of the cell, multi-view registration, grasp candidates, the camera arm's eyes.

Seed 001 §3.1 (``shared/seeds/001_3c3a64885f4bcf6f.txt``): the gripper arm's wrist RGB-D camera
is driven through 18 viewpoints and the views are merged by ICP (:mod:`perception.scan`, the
pipeline; its stages :mod:`~perception.scan_params`, :mod:`~perception.viewpoints`,
:mod:`~perception.depth`, :mod:`~perception.registration`, :mod:`~perception.scoring`,
:mod:`~perception.scan_result`, :mod:`~perception.scan_cache`, :mod:`~perception.workspace`), and a
GPD-style geometric detector proposes parallel-jaw grasps on the merged cloud, filtered for
reachability, score and spread (:mod:`perception.grasps`, the pipeline and its filter; its stages
:mod:`~perception.grasp_params`, :mod:`~perception.segmentation`, :mod:`~perception.grasp_detection`,
:mod:`~perception.grasp_set`). Seed 000 §III-E: :mod:`perception.camera`
renders the camera arm's image and :mod:`perception.tracker` simulates its 30 Hz pose tracker.
Shared by them: the scene's cameras (:mod:`perception.cameras`), the geoms' meshes
(:mod:`perception.geom_mesh`) and the typed errors under
:class:`~perception.errors.PerceptionError` (:mod:`perception.errors`).

Imports: ``control`` and ``scenes`` only (never ``server`` or ``webui``).
"""
