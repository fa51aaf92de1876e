"""The autonomy (paper 4.2-4.3): the task phases' motions, Obstacle Detection,
Exploration, the environment model and the grasp / hand-over dialogue.

Every task phase (:class:`~drake_skin.controller.config.PhaseConfig`) names a
``motion``; :class:`~drake_skin.controller.autonomy.config.AutonomyConfig`
``.motions`` defines it, by YAML tag (``!JointMove``, ``!BaseDrive``,
``!CartesianMove``, ``!Explore``, ``!Wriggle``).
:class:`~drake_skin.controller.autonomy.system.AutonomousMotion` outputs the
phase's motion as ``autonomy.velocity`` ``[q̇_arm (8); v; ω]``, which the
controller adds to its reactive command before all its limits.

- ``config``: the config dataclasses (no Drake systems: scenario.py composes them);
- ``kinematics``: ``RobotKinematics`` and the velocity maths of the motions;
- ``state``: the machine's state, its event log and ``Tick`` (one control tick);
- ``motions``: the runners of joint moves, base drives, Cartesian moves, wriggles;
- ``exploration``: the runner of Exploration;
- ``supervisor``: ``AutonomyMachine``, which runs the phase's motion and
  applies Obstacle Detection (stop, tap, collision, reverse, pause);
- ``system``: ``AutonomousMotion``, the stage around the machine;
- ``environment_model``: the surface model built from the recorded contacts;
- ``handover``: the grasp and hand-over dialogue;
- ``summary``: the autonomy's part of ``summary.json`` and the PLY export.
"""
