"""Self-collision avoidance in the skin's force paradigm (paper section 8).

"A collision detection system is running in the background.  Potential
self-collisions are detected by the system before the arm moves.  The collision
detection system and the tactile interaction system are based on the same
principle of generating forces acting on the robot."  Two stages do this, both
evaluated from the *measured* robot state only (they run on hardware too), on
the controller's own model of the robot (:class:`~.model.RobotCollisionModel`: a
MultibodyPlant + SceneGraph of the robot alone, one Diagram built once, by
default with one convex hull per link of its core and skin patches -- the same
distances as the detailed geometry on this robot, 3-7 times cheaper):

1. :class:`~.repulsion.SelfCollisionWrenches` -- repulsive *virtual* forces.  For
   every pair of robot links whose geometries (link cores and skin patches) come
   closer than ``d_influence``, the closest pair of their geometries gives one
   force of magnitude ``f(d)`` (the force law below) on each link at its
   witness point, along the separating direction (A is pushed away from B and B
   from A).  The result is a :class:`~drake_skin.signals.LinkWrenches` value of
   the skin's form (control point = mean of the link's witness points, moment
   about it, link frame) which
   :class:`~drake_skin.controller.jacobian_torque.JacobianTransposeTorque`
   superimposes with the skin's wrenches, exactly like a touch.

   Force law (a saturated FIRAS-type repulsion)::

       f(d) = min(gain * (1/d - 1/d_influence), force_max)   for 0 < d < d_influence
       f(d) = 0                                              for d >= d_influence
       f(d) = force_max                                      for d <= 0 (penetration)

   It is continuous at ``d_influence`` (a pair entering the influence zone
   feels no jolt), grows without bound as ``d -> 0`` before the saturation, and
   is bounded by ``force_max`` so one pair cannot swamp the controller's limits.
   With the defaults (gain 0.5 N m, 4 cm, 40 N): 4.2 N at 3 cm, 12.5 N at 2 cm,
   saturated below 9.4 mm.  One force per *link pair* (the pair's closest
   geometries), not per geometry pair, so the gain does not depend on how many
   skin patches a link carries.  The two forces of a pair are equal and
   opposite along the line through the witness points, so they exert no
   generalized force on the platform's x / y / yaw (or any joint proximal to
   both links): only the joints between the two links move.

2. :class:`~.guard.SelfCollisionGuard` -- the pre-command check ("detected before
   the arm moves").  Between the controller and the station: each control tick
   it predicts the configuration the arm command leads to within ``lookahead``
   seconds and, if any two links would come closer than ``d_min`` (plus a
   small margin on the set-point for the drive's compliance), scales the
   command down (bisection on a factor s in [0, 1]) until they do not.

   The two are complementary: the repulsion is a soft cushion that a strong
   push can overpower (its force saturates; the skin's Push command does not
   stop growing with the pressure), the guard is the hard limit.  In the
   bundled ``self_collision`` scenario the repulsion alone keeps the upper arm
   13.6 mm from the platform, the guard alone or both 20.7 mm, nothing 6.0 mm.

Which pairs.  Drake already filters geometries of one body (a skin patch and its
own link core; with link hulls there is one geometry per link anyway) and of
joint-adjacent bodies.  Of the remaining pairs, those
inside the gripper (``arm_link8`` vs. each finger: 4 cm apart at every
configuration, the palm in between; finger vs. finger: the pads close on each
other by design) are excluded by a collision filter on the model
(``SelfCollisionConfig.ignored_pairs``).  Measured on the bundled robot with
the default arm pose ``[0, 0.6, 0, 1.2, 0, 0.6, 0, 0]``: the closest remaining
pair is ``arm_link3`` vs. ``arm_link5`` (upper arm vs. forearm across the
elbow) at 43.1 mm, then ``arm_link7`` vs. ``gripper_palm`` at 60 mm and
``arm_link5`` vs. ``arm_link7`` at 71.8 mm.  Hence ``d_influence`` = 4 cm: at
the default pose nothing is inside it, so a robot at rest feels no
self-collision force (an 8 cm zone would push the elbow open at start).
Those "i, i+2" pairs across a short link are *not* excluded: folding the joint
between them does bring them into contact within the joint limits (e.g.
``arm_link7`` / ``gripper_palm`` penetrate at ``arm_joint8`` = 2 rad).

Rates and cost (2 cores, drake 1.51.1, ``benchmarks/bench_self_collision.py``):
one query with a 4 cm range costs 23 µs (nothing near) to 31 µs (two pairs
near) on the link hulls, 74-218 µs on the detailed 57 geometries; turning its
result into wrenches adds up to about 140 µs of Python when pairs are near.
The repulsion is queried every ``query_period`` (default 2 ms, every second
control tick) and held in state in between: its closed loop is slow (a time
constant of about 0.1 s at 2 cm with the default gains), so the hold costs
nothing in behaviour and halves the cost.  The guard decides every tick: one
query when nothing is near (the common case, 57 µs per tick in all), two near
a collision, up to ``2 (bisection_steps + 2)`` on a tick it scales, none while
it holds.  Both go through a :class:`~.cache.PairDistanceCache`: a per-link-pair
Lipschitz bound (:meth:`~.model.RobotCollisionModel.link_levers`) proves most
queries' answers from the last one, so with nothing near neither asks Drake at
all (repulsion + guard about 10-17 µs per tick instead of about 95 µs), and
near a collision only the pairs that could be in range are queried.  Where
that bound runs out (the arm moving: far pairs are trusted only up to 10 cm), a
compiled separating-axis bound on the link hulls at q
(:func:`~.bounds._separation_bound`, the links' poses by
:func:`~drake_skin.controller.jacobian_torque.forward_kinematics`) keeps
a pair out of a query: with every arm joint swinging at 1 rad/s the moving
control tick went from about 150 µs to 80 µs.  Closed loop, CPU
time of a whole simulation with and without self-collision avoidance (measured
before the cache): +12 % on ``push``, +17 % on ``self_collision``.

The modules:

- ``config``: :class:`~.config.SelfCollisionConfig` and its check (no Drake
  systems: scenario.py composes it);
- ``bounds``: the Lipschitz and separating-axis lower bounds of the pair
  distances (compiled) and their tolerances;
- ``model``: :class:`~.model.RobotCollisionModel` (the collision model, its
  pairs, levers and compiled pair shapes) and its query results,
  :class:`~.model.LinkPairDistances`;
- ``cache``: :class:`~.cache.PairDistanceCache`, the queries the bounds skip;
- ``repulsion``: the repulsive wrenches (compiled) and
  :class:`~.repulsion.SelfCollisionWrenches`;
- ``guard_tick``: the guard's state layout and its compiled tick
  (:func:`~.guard_tick.guard_tick_fast`);
- ``guard``: :class:`~.guard.SelfCollisionGuard`, the pre-command check.
"""
