"""Repulsive virtual forces between robot links: :class:`SelfCollisionWrenches`.

For every pair of robot links whose geometries come closer than
``d_influence``, the closest pair of their geometries gives one force of
magnitude ``f(d)`` on each link at its witness point, along the separating
direction (A is pushed away from B and B from A), as a
:class:`~drake_skin.signals.LinkWrenches` value of the skin's form (control
point = mean of the link's witness points, moment about it, link frame) which
:class:`~drake_skin.controller.jacobian_torque.JacobianTransposeTorque`
superimposes with the skin's wrenches, exactly like a touch.  The force law
(a saturated FIRAS-type repulsion)::

    f(d) = min(gain * (1/d - 1/d_influence), force_max)   for 0 < d < d_influence
    f(d) = 0                                              for d >= d_influence
    f(d) = force_max                                      for d <= 0 (penetration)

(0 at contact when ``gain`` is 0; a NaN distance or an undefined separating
direction gives no force).  One force per *link pair* (the pair's closest
geometries), not per geometry pair.  The wrenches are one compiled kernel
(:func:`self_collision_wrench_numbers`); see
:mod:`drake_skin.controller.self_collision` for the defaults.
"""

import math

import numpy as np

from drake_skin.controller.self_collision.cache import PairDistanceCache
from drake_skin.controller.self_collision.config import (
    SelfCollisionConfig,
    validate_self_collision_config,
)
from drake_skin.controller.self_collision.model import LinkPairDistances, RobotCollisionModel
from drake_skin.controller.stage import UNCHANGED, Input, Output, Stage, Var
from drake_skin.controller.wrench_aggregator import add_point_force, link_wrenches_from_sums
from drake_skin.jit import kernel
from drake_skin.signals import (
    NUM_ROBOT_DOFS,
    PORT_ROBOT_STATE,
    PORT_SELF_COLLISION_DISTANCE,
    PORT_SELF_COLLISION_WRENCHES,
    LinkWrenches,
)


@kernel
def _repulsion_numbers(link_a, link_b, distance, point_a, point_b, normal, rotation_a,
                       rotation_b, d_influence, gain, force_max, out):
    """The repulsive link wrenches of the link pairs (the module docstring) as the
    wrench numbers ``out`` (10 L, overwritten): ``[p (L, 3); [M; F] (L, 6); active
    (L)]`` flattened, the layout of :class:`SelfCollisionWrenches`' state.  The
    arrays are those of a :class:`LinkPairDistances` (int64 / float64).  Returns
    the number of pairs with a force.

    Each pair pushes A along the separating direction ``n`` (B toward A, world)
    and B against it: ``F_A = f R_WA^T n``, ``F_B = -f R_WB^T n`` in the links'
    frames.  A link's control point is the mean of its witness points and its
    moment is about it (eqs. 10-13 of the paper, as for the skin); each link's
    sums run over the A forces, then the B forces, in pair order.
    """
    n = out.shape[0] // 10
    num_pairs = distance.shape[0]
    contact = force_max if gain > 0.0 else 0.0  # the limit d -> 0+
    inverse_influence = 1.0 / d_influence
    magnitude = np.zeros(num_pairs)
    live = 0
    for k in range(num_pairs):
        ok = True
        for j in range(3):
            ok = ok and math.isfinite(normal[k, j])
        d = distance[k]
        if ok and d < d_influence:  # False for NaN
            if d <= 0.0:
                f = contact
            else:
                ramp = gain * (1.0 / max(d, 1e-12) - inverse_influence)
                f = ramp if ramp < force_max else force_max
            if f > 0.0:
                magnitude[k] = f
                live += 1
    # Per link: [count, sum c, sum c x F, sum F] (add_point_force).
    sums = np.zeros((n, 10))
    force = np.zeros(3)
    f_W = np.zeros(3)
    for side in range(2):
        for k in range(num_pairs):
            if not magnitude[k] > 0.0:
                continue
            for j in range(3):
                f_W[j] = magnitude[k] * normal[k, j]
            if side == 0:
                link = link_a[k]
                for i in range(3):
                    acc = 0.0
                    for j in range(3):
                        acc += rotation_a[k, j, i] * f_W[j]
                    force[i] = acc
                c0, c1, c2 = point_a[k, 0], point_a[k, 1], point_a[k, 2]
            else:
                link = link_b[k]
                for i in range(3):
                    acc = 0.0
                    for j in range(3):
                        acc += rotation_b[k, j, i] * f_W[j]
                    force[i] = -acc
                c0, c1, c2 = point_b[k, 0], point_b[k, 1], point_b[k, 2]
            add_point_force(sums, link, c0, c1, c2, force[0], force[1], force[2])
    link_wrenches_from_sums(sums, out[:3 * n].reshape((n, 3)),
                            out[3 * n:9 * n].reshape((n, 6)), out[9 * n:])
    return live


def self_collision_wrench_numbers(pairs: LinkPairDistances, num_links: int,
                                  config: SelfCollisionConfig) -> np.ndarray:
    """The repulsive link wrenches of ``pairs`` as the (10 L,) numbers ``[p; [M; F];
    active]`` (flattened, the repulsion's state layout), by the compiled kernel."""
    out = np.empty(10 * num_links)
    _repulsion_numbers(np.asarray(pairs.link_a, dtype=np.int64),
                       np.asarray(pairs.link_b, dtype=np.int64),
                       np.asarray(pairs.distance, dtype=float),
                       np.asarray(pairs.point_a, dtype=float),
                       np.asarray(pairs.point_b, dtype=float),
                       np.asarray(pairs.normal, dtype=float),
                       np.asarray(pairs.rotation_a, dtype=float),
                       np.asarray(pairs.rotation_b, dtype=float),
                       float(config.d_influence), float(config.gain),
                       float(config.force_max), out)
    return out


class SelfCollisionWrenches(Stage):
    """Repulsive link wrenches between robot links, from the measured state.

    .. code-block:: text

                              ┌───────────────────────┐
                              │                       ├─ self_collision.link_wrenches
      robot.state_measured ──►│ SelfCollisionWrenches │
                              │                       ├─ self_collision.distance
                              └───────────────────────┘

    - ``robot.state_measured`` (26): ``[q; v]`` of the robot; only q is used,
      set on the stage's own context of ``model`` (created once).
    - ``self_collision.link_wrenches``: abstract :class:`LinkWrenches` over
      ``model.body_names`` (a second input of the J^T stage).
    - ``self_collision.distance`` (2): ``[smallest link-pair distance (inf when
      none is within d_influence), number of link pairs within d_influence]``.

    State (numeric): ``wrenches``, the wrenches' numbers ``[p (L, 3); [M; F]
    (L, 6); active (L)]`` flattened (no deepcopy per update, unlike a Python
    object; the :class:`LinkWrenches` value is rebuilt from them), and
    ``distance``, the ``self_collision.distance`` output as it is.  Both are
    refreshed by the initialization and every ``config.query_period`` (held in
    between: a zero-order hold, no direct feedthrough).  Non-finite q gives
    zero wrenches and a NaN distance.

    The query goes through a :class:`PairDistanceCache`: while nothing was in
    range and its bounds prove nothing can be now, the update does nothing at
    all (no Drake call, no state change: :data:`UNCHANGED`).
    """

    name = "self_collision_wrenches"

    def __init__(self, model: RobotCollisionModel, config: SelfCollisionConfig | None = None):
        self.config = config = config if config is not None else SelfCollisionConfig()
        validate_self_collision_config(config)
        self.model = model
        self.body_names = model.body_names
        self._cache = PairDistanceCache(model)
        self._model_context = self._cache.context
        n = len(self.body_names)
        self._num_links = n
        self._zero_numbers = np.zeros(10 * n)  # the wrench numbers of no wrench
        self.period = config.query_period
        self.inputs = (Input(PORT_ROBOT_STATE, size=2 * NUM_ROBOT_DOFS),)
        self.state = (Var("wrenches", np.zeros(10 * n)),
                      Var("distance", np.array([math.inf, 0.0])))
        self.outputs = (
            Output(PORT_SELF_COLLISION_WRENCHES, model=LinkWrenches.zeros(self.body_names),
                   calc=lambda state, inputs, out: self.wrenches_from_state(state["wrenches"])),
            Output(PORT_SELF_COLLISION_DISTANCE, state="distance"))

    @property
    def queries(self) -> int:
        """Drake distance queries made so far (the bound answers the others)."""
        return self._cache.queries

    def calc_wrenches(self, q: np.ndarray) -> tuple[LinkWrenches, float, int]:
        """The wrenches, the smallest distance and the pair count at robot positions q."""
        pairs = self._cache.link_pair_distances(q, self.config.d_influence)
        if not len(pairs.distance):
            return LinkWrenches.zeros(self.body_names), math.inf, 0
        wrenches = self.wrenches_from_state(
            self_collision_wrench_numbers(pairs, self._num_links, self.config))
        return wrenches, float(pairs.distance.min()), len(pairs.distance)

    def update(self, t, state, inputs):
        # The state starts as a copy of the pre-tick one: ``distance`` is the held [d, n].
        result = self.query(inputs[PORT_ROBOT_STATE], state["distance"])
        if result is None:
            return UNCHANGED
        state["wrenches"], state["distance"] = result
        return None

    def initialize(self, state, inputs):
        """The same query as :meth:`update`, when a simulation is initialized."""
        return self.update(0.0, state, inputs)

    def query(self, x: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, list] | None:
        """The update without a context: the new ``(wrench numbers, [d, n])`` at state x
        given the held ``[d, n]``; None when nothing changes (nothing was in range
        and nothing is: the Lipschitz bound proves it, or the query finds nothing)."""
        q = np.asarray(x)[:NUM_ROBOT_DOFS]
        if np.isfinite(q).all():
            # No Drake call at all when the bound proves nothing in range (skipped).
            pairs, query = self._cache.pairs_within(q, self.config.d_influence)
            if not pairs:
                # Nothing in range: zero wrenches, [inf, 0] (what calc_wrenches gives);
                # no change at all when that is what is held (its wrenches are zero).
                nothing_held = held[1] == 0.0 and held[0] == math.inf
                return None if nothing_held else (self._zero_numbers.copy(), [math.inf, 0])
            found = self.model.link_pair_distances_of(query, pairs)
            return (self_collision_wrench_numbers(found, self._num_links, self.config),
                    [float(found.distance.min()), len(found.distance)])
        return self._zero_numbers.copy(), [math.nan, 0]

    def wrenches_from_state(self, numbers: np.ndarray) -> LinkWrenches:
        """The :class:`LinkWrenches` of the state's wrench numbers."""
        n = self._num_links
        return LinkWrenches(self.body_names, numbers[:3 * n].reshape(n, 3).copy(),
                            numbers[3 * n:9 * n].reshape(n, 6).copy(), numbers[9 * n:] > 0.5)


__all__ = ["SelfCollisionWrenches", "self_collision_wrench_numbers"]
