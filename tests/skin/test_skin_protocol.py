"""Tests of drake_skin.skin.protocol: the transmit rule and the bus load."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed

from drake_skin.skin.protocol import (
    CLASSIC_FRAME_BITS,
    WORST_CASE_FRAME_BITS,
    SkinTransmitter,
    TransmitConfig,
    bus_load,
    frame_bits,
    worst_case_bus_load,
)

DT = 0.001  # the control tick


def _run(tx: SkinTransmitter, pressed_at, t_end: float) -> list[tuple[float, np.ndarray]]:
    """Step at every tick up to t_end; ``pressed_at(t)`` gives the pressed mask."""
    sent = []
    for k in range(int(round(t_end / DT)) + 1):
        t = k * DT
        idx = tx.step(t, pressed_at(t))
        sent.append((t, idx))
    return sent


def _times(sent, i: int) -> np.ndarray:
    return np.array([t for t, idx in sent if i in idx])


# --------------------------------------------------------------------------- bus load


def test_frame_bits_of_an_8_byte_classic_frame():
    assert frame_bits(8, stuffing=False) == CLASSIC_FRAME_BITS == 111
    assert frame_bits(8) == WORST_CASE_FRAME_BITS == 135
    assert frame_bits(0, stuffing=False) == 47
    with pytest.raises(ValueError):
        frame_bits(9)


def test_all_45_segments_pressed_fit_on_a_1_mbit_bus():
    config = TransmitConfig()
    assert (config.min_interval, config.keepalive_period) == (0.010, 0.100)
    load = worst_case_bus_load(45, config, bitrate=1e6)
    assert load == pytest.approx(45 * 100 * 135 / 1e6) == pytest.approx(0.6075)
    assert load < 1.0
    # Without stuffing, and all idle (keep-alives only).
    assert bus_load(45 / 0.010, 1e6, CLASSIC_FRAME_BITS) == pytest.approx(0.4995)
    assert bus_load(45 / 0.100, 1e6) == pytest.approx(0.06075)
    # A 2 ms interval would not fit: 304 %; the shortest interval that fits is 6.075 ms.
    assert worst_case_bus_load(45, TransmitConfig(min_interval=0.002)) == pytest.approx(3.0375)
    assert worst_case_bus_load(45, TransmitConfig(min_interval=0.006075)) == pytest.approx(1.0)


def test_simulated_traffic_matches_the_computed_load():
    tx = SkinTransmitter(45)
    sent = _run(tx, lambda t: np.ones(45, bool), 1.0 - DT)
    frames = sum(len(idx) for _, idx in sent)
    assert frames == 45 * 100
    assert bus_load(frames / 1.0) == pytest.approx(worst_case_bus_load(45))


# --------------------------------------------------------------------------- transmit rule


def test_pressed_segment_sends_at_the_maximum_rate():
    tx = SkinTransmitter(3, TransmitConfig(min_interval=0.002, keepalive_period=0.1))
    sent = _run(tx, lambda t: np.array([True, False, False]), 0.02)
    assert np.allclose(np.diff(_times(sent, 0)), 0.002)
    assert _times(sent, 0)[0] == 0.0 and len(_times(sent, 0)) == 11
    assert not tx.idle[0]


def test_idle_segment_sends_keep_alives_with_the_idle_flag():
    tx = SkinTransmitter(2)
    sent = _run(tx, lambda t: np.zeros(2, bool), 0.35)
    assert np.allclose(_times(sent, 1), [0.0, 0.1, 0.2, 0.3])
    assert tx.idle.all()
    assert tx.sent_count.tolist() == [4, 4]


def test_release_is_reported_at_once_and_press_after_idle_too():
    tx = SkinTransmitter(1)  # 10 ms / 100 ms

    def pressed(t):
        return np.array([0.050 <= t < 0.0755])

    sent = _run(tx, pressed, 0.3)
    times = _times(sent, 0)
    # Power-up keep-alive at 0; press at 50 ms -> at once, every 10 ms; release at
    # 76 ms -> idle frame at 80 ms (rate limit); then keep-alives every 100 ms.
    assert np.allclose(times, [0.0, 0.05, 0.06, 0.07, 0.08, 0.18, 0.28])
    idle_flags = []
    tx.reset()
    for t, _ in sent:
        if len(tx.step(t, pressed(t))):
            idle_flags.append(bool(tx.idle[0]))
    assert idle_flags == [True, False, False, False, True, True, True]


def test_counter_rolls_mod_16():
    tx = SkinTransmitter(2)
    counters = []
    for k in range(20):
        idx = tx.step(k * 0.01, np.array([True, False]))
        if 0 in idx:
            counters.append(int(tx.counter[0]))
    assert counters == [k % 16 for k in range(20)]
    assert tx.counter[1] == 1  # keep-alives at t = 0 and 0.1 carried 0 and 1
    tx.step(0.2, np.array([True, False]))
    assert tx.counter[1] == 2


def test_bad_arguments():
    with pytest.raises(ValueError, match="min_interval"):
        TransmitConfig(min_interval=0.2, keepalive_period=0.1)
    with pytest.raises(ValueError, match="min_interval"):
        TransmitConfig(min_interval=0.0)
    loaded = yaml_load_typed(schema=TransmitConfig, data="{min_interval: 0.5}")
    with pytest.raises(ValueError, match="min_interval"):
        SkinTransmitter(2, loaded)  # YAML skips __post_init__: checked again
    tx = SkinTransmitter(2)
    with pytest.raises(ValueError, match="shape"):
        tx.step(0.0, np.zeros(3, bool))
    tx.step(1.0, np.zeros(2, bool))
    with pytest.raises(ValueError, match="backwards"):
        tx.step(0.5, np.zeros(2, bool))
    tx.reset()
    assert tx.step(0.5, np.zeros(2, bool)).tolist() == [0, 1]


# --------------------------------------------------------------------------- kernel


def _step_reference(state, t, pressed, config):
    """The numpy form of the transmit rule (the pre-kernel SkinTransmitter.step)."""
    last_sent, counter, idle, sent_count = state
    since = t - last_sent
    may_send = since >= config.min_interval - 1e-9
    keepalive_due = since >= config.keepalive_period - 1e-9
    changed = pressed == idle
    send = may_send & (pressed | changed | keepalive_due)
    idx = np.flatnonzero(send)
    last_sent[idx] = t
    counter[idx] = (counter[idx] + 1) % 16
    idle[idx] = ~pressed[idx]
    sent_count[idx] += 1
    return idx


@pytest.mark.parametrize("seed", range(5))
def test_kernel_matches_the_numpy_rule_on_random_press_sequences(seed):
    rng = np.random.default_rng(seed)
    n = 45
    config = TransmitConfig(min_interval=0.002 * (1 + seed), keepalive_period=0.05)
    tx = SkinTransmitter(n, config)
    ref = (np.full(n, -np.inf), np.full(n, 15), np.ones(n, bool), np.zeros(n, np.int64))
    pressed = np.zeros(n, bool)
    for k in range(400):
        flip = rng.random(n) < 0.05
        pressed = pressed ^ flip
        t = k * DT
        due = tx.due(t, pressed)
        idx = tx.step(t, pressed)
        assert idx.tolist() == _step_reference(ref, t, pressed, config).tolist()
        assert due == bool(len(idx))
        for a, b in zip((tx.last_sent, tx.counter, tx.idle, tx.sent_count), ref, strict=True):
            np.testing.assert_array_equal(a, b)
    copy = tx.copy()
    copy.step(400 * DT, ~pressed)
    assert not np.array_equal(copy.last_sent, tx.last_sent)  # independent arrays
