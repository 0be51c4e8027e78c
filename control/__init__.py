"""Pure control algorithms of the haptic shared-control console (numpy, scipy, pinocchio only).

No threads, clocks, I/O, MuJoCo or UI in here: every function is a pure map of its arguments,
time steps ``dt`` (s) are passed in, and parameters are frozen dataclasses validated on
construction (:class:`control.errors.ParameterError`). Seed 001 is
``shared/seeds/001_3c3a64885f4bcf6f.txt`` (haptic shared control for grasping, §3.2).

Notation (shared by every module)
---------------------------------
Frames: ``W`` fixed world, ``M`` master handle, ``S`` slave end-effector (gripper TCP),
``hand`` the operator's hand (the browser gizmo), ``O`` an object, ``C`` a camera (OpenCV
optical frame: z forward, x right, y down), ``F`` the TCP frame a camera is mounted on.

- Positions ``p_m``, ``p_s``, ``p_hand``, ``p_o``: (3,) m, of the frame origin in W, expressed in W.
- Orientations ``R_m``, ``R_s``, ``R_hand``: (3, 3) rotation matrices world-from-local
  (``R_s`` maps S coordinates to W coordinates; its columns are S's axes in W).
- Transforms ``T_ab``: (4, 4) homogeneous, the pose of frame b in frame a (``p_a = R_ab p_b +
  t_ab``), lowercase frame letters with ``w`` the world: ``T_wc`` (camera in W), ``T_ws`` (gripper
  TCP in W), ``T_fc`` / ``T_sc`` (a camera's mount on its TCP); ``R_ab``, ``t_ab`` their parts.
  Pinocchio placements keep Pinocchio's names (``oMf``, ``oMd``: ``o`` is the world).
- Quaternions: (4,) ``(w, x, y, z)``, unit norm, the same rotation as the matrix
  world-from-local. :mod:`control.rotations` is the only module that converts to scipy's
  ``(x, y, z, w)``.
- Twists ``v = [ṗ; ω]`` (``v_m``, ``v_s``, ``v_hand``): (6,) linear first (m/s) then angular
  (rad/s), both in W (Pinocchio's ``LOCAL_WORLD_ALIGNED`` convention for a frame).
- Wrenches ``τ = [f; m]``: (6,) force (N) then torque (N·m), both in W, applied at the frame
  origin.
- Joint configuration ``q``: (6,) rad for the six revolute joints of the Viper s850;
  Jacobian ``J``: (6, 6) with ``v_s = J q̇`` (world-aligned, at the gripper frame).
- Rotation vectors (``θu``): (3,) rad; ``exp_so3`` / ``log_so3`` map them to and from SO(3).
  A left increment ``R ← exp_so3(ω dt) R`` integrates a world-frame angular velocity.

Modules: :mod:`~control.rotations` (SO(3) helpers and the batched quaternion kernels),
:mod:`~control.master` (virtual haptic master, eq. 1), :mod:`~control.coupling` (master/slave
coupling and clutch, eq. 3), :mod:`~control.feedback` (damping of the feedback, eq. 2, 19),
:mod:`~control.constraints` (joint-limit and singularity cues, eq. 4-10),
:mod:`~control.dls` (damped least squares, joint-velocity limits, the Viper s850's limits),
:mod:`~control.arm_kinematics` (batched forward kinematics, ``det J`` and its gradient),
:mod:`~control.ik` (every inverse kinematics), :mod:`~control.guidance` (multi-target grasp
guidance, seed 001 eq. 11-18), :mod:`~control.shared_fixed` (condition SF, seed 001 eq. 20-25),
:mod:`~control.bspline` and :mod:`~control.quatspline` (position and quaternion B-splines, seed 000
eq. 1-2, App. A-B), :mod:`~control.trajectory` (the planned trajectory and its editing, seed 000
eq. 1-7), :mod:`~control.plan_cost` (its joint-limit and singularity cost, seed 000 §IV),
:mod:`~control.corrector` (the autonomous corrector and the integral cue, seed 000 eq. 8-12, 16),
:mod:`~control.pspm` (passive set-position modulation, seed 000 eq. 15-17),
:mod:`~control.camera_model` (the pinhole camera), :mod:`~control.ibvs` (camera-arm visual
servoing, seed 000 §III-E), :mod:`~control.min_jerk` (the minimum-jerk profile),
:mod:`~control.params` (tunable declarations and shared field checks),
:mod:`~control.errors` (the typed errors, under :class:`~control.errors.ControlError`).
"""
