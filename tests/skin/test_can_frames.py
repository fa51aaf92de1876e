"""Tests of drake_skin.skin.frames: the DBC, the cantools encoder and the batch decoder."""

from __future__ import annotations

import copy
import math

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_skin.errors import ConfigError
from drake_skin.skin.frames import (
    DBC_PATH,
    DEFAULT_CAN_IDS,
    VOLTS_PER_LSB,
    FaultKind,
    FrameList,
    SkinFrameCodec,
    Status,
    skin_dbc_text,
)

CODEC = SkinFrameCodec()
DB = cantools.database.load_file(str(DBC_PATH))


def _frame(can_id=0x101, data=bytes(8), **kw) -> can.Message:
    kw.setdefault("is_extended_id", False)
    return can.Message(arbitration_id=can_id, data=data, **kw)


# --------------------------------------------------------------------------- the DBC


def test_bundled_dbc_is_the_generated_text():
    assert DBC_PATH.read_text() == skin_dbc_text()


def test_dbc_defines_45_classic_frames_with_the_documented_signals():
    assert [m.frame_id for m in DB.messages] == list(range(0x101, 0x12E))
    assert len(DEFAULT_CAN_IDS) == 45
    msg = DB.get_message_by_frame_id(0x12D)
    assert msg.name == "SKIN_12D" and msg.length == 8
    assert not msg.is_extended_frame and not msg.is_fd
    sig = {s.name: s for s in msg.signals}
    for name in ("u_x", "u_y", "u_p"):
        assert (sig[name].start, sig[name].length, sig[name].unit) == (
            {"u_x": 0, "u_y": 16, "u_p": 32}[name], 16, "V")
        assert sig[name].scale == 5.0 / 4095 == VOLTS_PER_LSB
        assert (sig[name].minimum, sig[name].maximum) == (0, 5)
    assert 4095 * VOLTS_PER_LSB == 5.0
    assert round(VOLTS_PER_LSB * 1e3, 3) == 1.221  # mV per LSB
    assert [(sig[n].start, sig[n].length) for n in ("counter", "fault", "saturated", "idle")] == [
        (48, 4), (52, 1), (53, 1), (54, 1)]


def test_skin_dbc_text_rejects_bad_ids():
    with pytest.raises(ValueError, match="11-bit"):
        skin_dbc_text([0x101, 0x101])
    with pytest.raises(ValueError, match="11-bit"):
        skin_dbc_text([0x800])


# --------------------------------------------------------------------------- encoding


def test_encode_round_trip():
    msg = CODEC.encode(0x10A, 1.0, 2.5, 4.0, counter=13, status=Status.IDLE | Status.FAULT,
                       timestamp=12.5)
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, msg.timestamp) == (0x10A, False, 8,
                                                                                12.5)
    d = CODEC.decode_batch([msg])
    assert d.error.tolist() == [FaultKind.OK]
    assert d.index.tolist() == [9]
    assert d.counter.tolist() == [13] and d.flags.tolist() == [5]
    assert d.timestamp.tolist() == [12.5]
    # Quantized to the nearest 12-bit code: within half an LSB.
    for got, want in ((d.ux[0], 1.0), (d.uy[0], 2.5), (d.up[0], 4.0)):
        assert abs(got - want) <= VOLTS_PER_LSB / 2
    assert d.ux[0] == 819 * VOLTS_PER_LSB  # round(1.0 / (5/4095)) = 819
    assert cantools.database.load_file(str(DBC_PATH)).decode_message(
        0x10A, msg.data, decode_choices=False)["u_y"] == d.uy[0]


def test_encode_rejects_bad_arguments():
    with pytest.raises(ValueError, match="0x200"):
        CODEC.encode(0x200, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="u_p"):
        CODEC.encode(0x101, 1.0, 1.0, 5.1)
    with pytest.raises(ValueError, match="not finite"):
        CODEC.encode(0x101, math.nan, 1.0, 1.0)
    with pytest.raises(ValueError, match="status"):
        CODEC.encode(0x101, 1.0, 1.0, 1.0, status=8)
    with pytest.raises(ValueError, match="counter"):
        CODEC.encode(0x101, 1.0, 1.0, 1.0, counter=16)
    with pytest.raises(ValueError, match="outside"):
        CODEC.encode_batch([0x101], [1.0], [-0.1], [1.0], [0], [0], [0.0])
    with pytest.raises(ValueError, match="0x100"):
        CODEC.encode_batch([0x100], [1.0], [1.0], [1.0], [0], [0], [0.0])


volts = st.floats(0.0, 5.0, allow_nan=False)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.sampled_from(DEFAULT_CAN_IDS), volts, volts, volts,
                          st.integers(0, 15), st.integers(0, 7),
                          st.floats(0, 1e6, allow_nan=False)), min_size=1, max_size=20))
def test_encode_batch_is_bit_identical_to_cantools_encode(rows):
    cols = list(zip(*rows, strict=True))
    fast = CODEC.encode_batch(*[np.array(c) for c in cols])
    for msg, row in zip(fast, rows, strict=True):
        ref = CODEC.encode(*row)
        assert msg.data == ref.data
        assert (msg.arbitration_id, msg.timestamp, msg.dlc, msg.is_extended_id) == (
            ref.arbitration_id, ref.timestamp, ref.dlc, ref.is_extended_id)


# --------------------------------------------------------------------------- decoding


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.sampled_from(DEFAULT_CAN_IDS), st.binary(min_size=8, max_size=8)),
                min_size=1, max_size=30))
def test_decode_agrees_bit_for_bit_with_cantools(rows):
    frames = [_frame(i, data) for i, data in rows]
    d = CODEC.decode_batch(frames)
    for k, (i, data) in enumerate(rows):
        ref = DB.decode_message(i, data, decode_choices=False)
        got = (d.ux[k], d.uy[k], d.up[k])
        assert got == (ref["u_x"], ref["u_y"], ref["u_p"])  # exact float equality
        assert d.counter[k] == ref["counter"]
        assert d.flags[k] == ref["fault"] | ref["saturated"] << 1 | ref["idle"] << 2
        in_range = all(0 <= ref[n] <= 5 for n in ("u_x", "u_y", "u_p"))
        assert d.error[k] == (FaultKind.OK if in_range else FaultKind.OUT_OF_RANGE)
        assert d.index[k] == i - 0x101


def test_every_codec_error_kind_is_detected():
    good = CODEC.encode(0x101, 1.0, 1.0, 1.0)
    frames = [
        good,
        _frame(0x102, is_error_frame=True),
        _frame(0x103, is_remote_frame=True, dlc=8, data=None),
        _frame(0x104, is_fd=True, data=bytes(8)),
        _frame(0x105, is_extended_id=True),
        _frame(0x200),
        _frame(0x106, data=bytes(7)),
        can.Message(arbitration_id=0x107, is_extended_id=False, dlc=7, data=bytes(8)),
        _frame(0x108, timestamp=math.inf),
        _frame(0x109, data=(4096).to_bytes(2, "little") + bytes(6)),
        object(),
    ]
    d = CODEC.decode_batch(frames)
    assert [FaultKind(e) for e in d.error] == [
        FaultKind.OK, FaultKind.ERROR_FRAME, FaultKind.REMOTE_FRAME, FaultKind.FD_FRAME,
        FaultKind.EXTENDED_ID, FaultKind.UNKNOWN_ID, FaultKind.WRONG_LENGTH,
        FaultKind.WRONG_LENGTH, FaultKind.NON_FINITE, FaultKind.OUT_OF_RANGE,
        FaultKind.MALFORMED]
    # Frames of segments keep their index; foreign ones get -1.
    assert d.index.tolist() == [0, -1, 2, 3, -1, -1, 5, 6, 7, 8, -1]
    # The out-of-range value is decoded (4096 codes), the others' payloads are not.
    assert d.ux[9] == 4096 * VOLTS_PER_LSB
    assert d.ux[1:8].tolist() == [0.0] * 7


def test_codec_with_a_subset_of_ids_orders_the_index_by_them():
    codec = SkinFrameCodec(can_ids=[0x105, 0x101])
    d = codec.decode_batch([_frame(0x101), _frame(0x105), _frame(0x102)])
    assert d.index.tolist() == [1, 0, -1]
    assert d.error.tolist() == [FaultKind.OK, FaultKind.OK, FaultKind.UNKNOWN_ID]
    with pytest.raises(ValueError, match="0x102"):
        codec.encode(0x102, 1.0, 1.0, 1.0)
    with pytest.raises(ConfigError, match="CAN id 0x300"):
        SkinFrameCodec(can_ids=[0x300])


def test_decode_of_an_empty_batch():
    d = CODEC.decode_batch([])
    assert len(d) == 0 and d.ux.shape == (0,) and d.error.dtype == np.uint8


frame_strategy = st.builds(
    lambda i, ext, remote, err, fd, data, dlc, ts: can.Message(
        arbitration_id=i, is_extended_id=ext, is_remote_frame=remote, is_error_frame=err,
        is_fd=fd, data=data, dlc=dlc, timestamp=ts),
    st.one_of(st.sampled_from(DEFAULT_CAN_IDS), st.integers(0, 0x1FFFFFFF)),
    st.booleans(), st.booleans(), st.booleans(), st.booleans(),
    st.binary(max_size=64), st.one_of(st.none(), st.integers(0, 64)),
    st.one_of(st.floats(), st.floats(0, 1e9)))


def _reference_kind(m: can.Message) -> FaultKind:
    """The documented checks, one frame at a time, in order."""
    if m.is_error_frame:
        return FaultKind.ERROR_FRAME
    if m.is_remote_frame:
        return FaultKind.REMOTE_FRAME
    if m.is_fd:
        return FaultKind.FD_FRAME
    if m.is_extended_id:
        return FaultKind.EXTENDED_ID
    if m.arbitration_id not in DEFAULT_CAN_IDS:
        return FaultKind.UNKNOWN_ID
    if m.dlc != 8 or len(m.data) != 8:
        return FaultKind.WRONG_LENGTH
    if not math.isfinite(m.timestamp):
        return FaultKind.NON_FINITE
    raw = np.frombuffer(bytes(m.data[:6]), "<u2")
    return FaultKind.OUT_OF_RANGE if np.any(raw > 4095) else FaultKind.OK


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.lists(frame_strategy, max_size=25))
def test_decode_never_raises_and_classifies_every_frame(frames):
    d = CODEC.decode_batch(frames)
    assert len(d) == len(frames)
    assert [FaultKind(e) for e in d.error] == [_reference_kind(m) for m in frames]
    payload = np.isin(d.error, [FaultKind.OK, FaultKind.NON_FINITE, FaultKind.OUT_OF_RANGE])
    assert np.all(d.ux[~payload] == 0.0) and np.all(d.counter[~payload] == 0)
    assert d.word.dtype == np.uint64 and np.all(d.word[~payload] == 0)
    assert [int(w) for w in d.word[payload]] == [
        int.from_bytes(bytes(m.data), "little") for m, p in zip(frames, payload, strict=True) if p]
    attributable = [not (m.is_error_frame or m.is_extended_id)
                    and m.arbitration_id in DEFAULT_CAN_IDS for m in frames]
    assert d.index.tolist() == [m.arbitration_id - 0x101 if a else -1
                                for m, a in zip(frames, attributable, strict=True)]


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.lists(st.one_of(frame_strategy, st.none(), st.integers(), st.text(max_size=3)),
                max_size=10))
def test_decode_never_raises_on_objects_that_are_not_frames(items):
    d = CODEC.decode_batch(items)
    for k, item in enumerate(items):
        if isinstance(item, can.Message):
            assert d.error[k] == _reference_kind(item)
        else:
            assert d.error[k] == FaultKind.MALFORMED and d.index[k] == -1


def test_an_arbitration_id_that_is_not_an_integer_is_malformed():
    """python-can wants an int id; a float (even 257.0), a string or None is no id.
    numpy integers and bools are integers."""
    data = CODEC.encode(0x101, 1.0, 2.0, 3.0, counter=4).data
    odd = [_frame(257.0, data), _frame("257", data), _frame(None, data), _frame(math.nan, data)]
    fine = [_frame(np.int64(0x101), data), _frame(np.uint16(0x102), data)]
    d = CODEC.decode_batch([*odd, *fine])
    assert [FaultKind(e) for e in d.error] == [FaultKind.MALFORMED] * 4 + [FaultKind.OK] * 2
    assert d.index.tolist() == [-1] * 4 + [0, 1] and d.can_id.tolist()[:4] == [-1] * 4
    assert d.counter.tolist() == [0] * 4 + [4, 4]
    # The good-batch path hands such a batch to the general path and agrees.
    _assert_same_decoding(CODEC.decode_batch(odd[:1]), CODEC._decode_any(odd[:1], 1))
    _assert_same_decoding(CODEC.decode_batch(fine), CODEC._decode_any(fine, 2))


def test_data_mask_selects_the_values_and_status_bits():
    # u_x, u_y, u_p (bits 0-47), fault, saturated, idle (52-54); not the counter (48-51),
    # not the reserved bits (55-63).
    assert CODEC.data_mask == (1 << 48) - 1 | 0b111 << 52
    a = CODEC.encode(0x101, 1.0, 2.0, 3.0, counter=4, status=Status.SATURATED)
    b = CODEC.encode(0x101, 1.0, 2.0, 3.0, counter=9, status=Status.SATURATED)
    b.data[7] = 0xFF  # reserved
    d = CODEC.decode_batch([a, b])
    assert d.word[0] != d.word[1] and d.word[0] & CODEC.data_mask == d.word[1] & CODEC.data_mask


# --------------------------------------------------------------------------- errors and values


def test_unusable_dbc_files_raise_config_error_naming_the_file(tmp_path):
    with pytest.raises(ConfigError, match="nowhere.dbc: no such DBC file"):
        SkinFrameCodec(tmp_path / "nowhere.dbc")
    broken = tmp_path / "broken.dbc"
    broken.write_text("BO_ this is not a dbc")
    with pytest.raises(ConfigError, match="broken.dbc: cannot parse DBC"):
        SkinFrameCodec(broken)
    missing = tmp_path / "missing.dbc"
    missing.write_text(skin_dbc_text([0x101]).replace(" SG_ idle : 54|1@1+ (1,0) [0|1] \"\" "
                                                      "CONTROLLER\n", "").replace(
        'VAL_ 257 idle 0 "pressed" 1 "idle" ;\n', ""))
    with pytest.raises(ConfigError, match="missing.dbc: message SKIN_101: idle: signal missing"):
        SkinFrameCodec(missing)
    extended = tmp_path / "extended.dbc"
    extended.write_text(skin_dbc_text([0x101]).replace(" 257 ", f" {0x80000101} "))
    with pytest.raises(ConfigError, match="extended.dbc: message SKIN_101: skin frames are"):
        SkinFrameCodec(extended)


def test_frame_list_copies_are_shallow():
    msg = CODEC.encode(0x101, 1.0, 1.0, 1.0)
    frames = FrameList([msg])
    for dup in (copy.copy(frames), copy.deepcopy(frames)):
        assert isinstance(dup, FrameList) and dup == frames and dup is not frames
        assert dup[0] is msg


# --------------------------------------------------------------------------- the fast path


def _assert_same_decoding(a, b):
    for name in ("can_id", "index", "ux", "uy", "up", "counter", "flags", "timestamp", "error",
                 "word"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), name


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.sampled_from(DEFAULT_CAN_IDS), st.integers(0, 4095),
                          st.integers(0, 4095), st.integers(0, 4095), st.integers(0, 127),
                          st.one_of(st.integers(0, 0), st.integers(1, 255)),
                          st.floats(-1e9, 1e9, allow_nan=False)), min_size=1, max_size=50))
def test_the_good_batch_path_equals_the_general_path(rows):
    """decode_batch's path for batches of good frames gives what the per-frame checks give."""
    frames = []
    for can_id, ux, uy, up, status, reserved, ts in rows:
        data = (ux | uy << 16 | up << 32 | status << 48 | reserved << 56).to_bytes(8, "little")
        frames.append(_frame(can_id, data, timestamp=ts))
    fast = CODEC.decode_batch(frames)
    assert not fast.error.any()
    _assert_same_decoding(fast, CODEC._decode_any(frames, len(frames)))


def test_the_good_batch_path_hands_anything_unusual_to_the_general_path():
    good = [CODEC.encode(0x101 + k, 1.0, 2.0, 3.0, counter=k) for k in range(4)]
    huge = _frame(0x101, timestamp=1e308)  # finite, but the batch's sum overflows
    for odd in (huge, _frame(0x102, data=(4095).to_bytes(2, "little") + bytes(6)),
                _frame(0x103, is_fd=True), _frame(0x104, data=bytes(7)), _frame(0x7FF),
                can.Message(arbitration_id=-1, is_extended_id=False, data=bytes(8))):
        frames = [*good, odd, odd] if odd is huge else [*good, odd]
        _assert_same_decoding(CODEC.decode_batch(frames), CODEC._decode_any(frames, len(frames)))
    d = CODEC.decode_batch([*good, huge, huge])
    assert not d.error.any()  # 1e308 is a finite timestamp


def test_the_good_batch_path_with_signals_of_different_scales(tmp_path):
    path = tmp_path / "scaled.dbc"
    path.write_text(skin_dbc_text().replace(
        f' SG_ u_p : 32|16@1+ ({VOLTS_PER_LSB!r},0) [0|5] "V"',
        ' SG_ u_p : 32|16@1+ (0.002,-1) [-1|20] "V"'))
    codec = SkinFrameCodec(path)
    rng = np.random.default_rng(2)
    frames = [_frame(int(i), (int(x) | int(y) << 16 | int(p) << 32 | int(c) << 48).to_bytes(
        8, "little")) for i, x, y, p, c in zip(rng.choice(DEFAULT_CAN_IDS, 30),
                                                rng.integers(0, 4096, 30),
                                                rng.integers(0, 4096, 30),
                                                rng.integers(0, 10501, 30),
                                                rng.integers(0, 128, 30), strict=True)]
    fast = codec.decode_batch(frames)
    assert not fast.error.any() and fast.up.max() > 5.0
    _assert_same_decoding(fast, codec._decode_any(frames, len(frames)))
    ref = cantools.database.load_file(str(path)).decode_message(
        frames[0].arbitration_id, frames[0].data, decode_choices=False)
    assert (fast.ux[0], fast.up[0]) == (ref["u_x"], ref["u_p"])
    frames.append(_frame(0x101, (10501 << 32).to_bytes(8, "little")))  # u_p > 20 V
    d = codec.decode_batch(frames)
    assert d.error[-1] == FaultKind.OUT_OF_RANGE and not d.error[:-1].any()
