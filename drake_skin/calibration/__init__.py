"""Interactive skin calibration (paper section 4.4): presses -> voltage quads, tare, gains.

On a live bus or in simulation.  The modules, bottom up:

- :mod:`~drake_skin.calibration.config`: ``CalibrationConfig`` (light: no Drake).
- :mod:`~drake_skin.calibration.points`: the points to press, the fits, localisation errors.
- :mod:`~drake_skin.calibration.press`: ``PressDetector`` (which segment is pressed).
- :mod:`~drake_skin.calibration.progress`: the progress file, the layout fingerprint.
- :mod:`~drake_skin.calibration.report`: the per-segment report.
- :mod:`~drake_skin.calibration.session`: ``CalibrationSession``, the procedure.
- :mod:`~drake_skin.calibration.display`: the calibration pose, the Meshcat display.
- :mod:`~drake_skin.calibration.live`: a session on a live python-can bus.
- :mod:`~drake_skin.calibration.sim`: the calibration in simulation (a virtual user).

The procedure, for each requested segment (``docs/calibration.md``):

1. **Tare.**  Nobody touches the skin for ``tare_duration``; the idle
   (keep-alive) frames' pressure channel gives each segment's zero-pressure
   baseline ``tare`` (mean).  A touch during it restarts it.
2. **Characteristic points.**  A geometrical model of the robot is shown
   (:class:`~.display.CalibrationDisplay`, Meshcat) with one point of one
   segment's patch highlighted at a time (:func:`~.points.characteristic_points`):
   its four corners (inset from the edges by ``corner_inset``, so that a
   fingertip on a corner does not also press the neighbours), and on curved,
   non-rectangular or small patches also the four edge midpoints and the
   centre (nine points).  The robot stands in a known pose
   (:func:`~.display.calibration_pose`: the arm straight up, where no link
   hides another's skin).  The user presses the point;
   :class:`~.press.PressDetector` finds the segment that reports the press,
   waits for a stable reading and records ``(segment, u, u_p, force)`` for
   that point ``(λ, α)``.
3. **Fit.**  When a segment's points are done its corners v1..v4 are fitted by
   linear least squares (:func:`~.points.fit_quad`: eq. 1 is linear in the
   corner voltages for known (λ, α)) -- by default regularised towards the
   previous calibration by the ratio of the pressing accuracy (in volts) to
   the expected spread of the true corners (``prior_spread``), unless the data
   contradict it -- and ``k_press`` from the presses' known force
   (:func:`~.points.fit_k_press`).
4. **Write.**  When every requested segment is done, the calibration file (the
   skin-layout schema, :func:`~drake_skin.skin.layout.save_skin_layout`'s
   format) is written atomically; segments not requested keep their previous
   calibration.
5. **Check.**  A few check points per segment are pressed again; the report
   gives the localisation error there with the previous and the new
   calibration (:func:`~.report.segment_reports`).

Mistakes are caught and the point is asked for again (:class:`~.press.Outcome`):
a stable press on the wrong segment, two segments pressed at once, no press
within ``press_timeout``, no stable reading within ``stable_timeout`` of the
first touch, and, when a segment's points are complete, a fitted quad that is
not strictly convex (:func:`~drake_skin.skin.segments.quad_is_valid`: the point at
the reflex corner is asked again) or, with more than four points, a point that
the fit locates more than ``max_residual`` from where it was asked for.

Progress (tare, every recorded point, attempts and mistakes, the starting
calibration of every segment) is saved atomically after every attempt to
``OUT.progress.json`` (:func:`~.progress.progress_path`); the same command
resumes where it stopped.  A finished calibration keeps its progress file
(``complete: true``), so running the same command again only reports; other
segments, or ``restart=True``, start afresh.  The disk is the truth: a
progress file is validated in full when it is loaded and a corrupt one is
refused (ConfigError naming the file, the item and the field; never used,
never overwritten), and a calibration file that the progress says was written
but is missing or unreadable is rewritten from the progress.

:class:`~.session.CalibrationSession` is the procedure as a state machine fed
with the frames of any source (``session.step(t, frames)``): a live python-can
bus (:func:`~.live.run_bus_calibration`), a log, or the simulated skin
(:mod:`drake_skin.calibration.sim`, where a seeded virtual user presses with
the simulated hand).

Errors: :class:`~drake_skin.errors.CalibrationError` names the file, the segment
and the field (an unfinished progress file of another calibration, a segment
that sends nothing during the tare, too many failed attempts, an unusable fit,
a written calibration file whose calibrated segments differ from the
progress); :class:`~drake_skin.errors.ConfigError` for a corrupt progress
file, unknown segment ids or a previous calibration whose geometry differs.
"""
