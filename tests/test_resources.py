"""resources.py: the bundled data files and the cache of values built from files."""

import dataclasses

import numpy as np
import pytest

from drake_skin.resources import BUILT_CACHE_SIZE, built_from_files, model_path
from drake_skin.skin.layout import load_skin_layout, save_skin_layout


def test_model_path_names_an_installed_file():
    assert model_path("sdf", "robot.sdf").is_file()


def test_a_value_is_built_once_while_its_file_is_unchanged(tmp_path):
    path = tmp_path / "data.txt"
    path.write_text("a")
    builds = []

    def build():
        builds.append(path.read_text())
        return object()

    first = built_from_files(build, (path,))
    assert built_from_files(build, (path,)) is first
    assert built_from_files(build, (path,), key=2) is not first  # another key
    path.write_text("b")  # same size, maybe the same timestamp: the content decides
    assert built_from_files(build, (path,)) is not first
    assert builds == ["a", "a", "b"]


def test_an_unreadable_file_is_never_cached_and_errors_are_not_kept(tmp_path):
    missing = tmp_path / "missing.txt"
    calls = []

    def build():
        calls.append(1)
        raise FileNotFoundError(missing)

    for _ in range(2):
        with pytest.raises(FileNotFoundError):
            built_from_files(build, (missing,))
    assert len(calls) == 2
    path = tmp_path / "bad.txt"
    path.write_text("x")
    for _ in range(2):
        with pytest.raises(ValueError):
            built_from_files(lambda: int("x"), (path,))


def test_the_cache_keeps_the_most_recently_used_values(tmp_path):
    paths = [tmp_path / f"{k}.txt" for k in range(BUILT_CACHE_SIZE + 1)]
    for k, p in enumerate(paths):
        p.write_text(str(k))

    def build_of(p):
        return built_from_files(lambda: [p.read_text()], (p,))

    first = build_of(paths[0])
    for p in paths[1:]:
        build_of(p)
    assert build_of(paths[0]) is not first  # the oldest went when the cache was full


def test_a_layout_is_read_once_and_cannot_be_modified(tmp_path):
    path = tmp_path / "layout.yaml"
    bundled = load_skin_layout()
    assert load_skin_layout() is bundled
    with pytest.raises(ValueError, match="read-only"):
        bundled.voltages[0, 0, 0] = 1.0
    save_skin_layout(bundled, path)
    copy = load_skin_layout(path)
    assert copy is not bundled and copy.fingerprint() == bundled.fingerprint()
    changed = bundled.tare.copy()
    changed[3] = 0.05
    save_skin_layout(dataclasses.replace(bundled, tare=changed), path)
    again = load_skin_layout(path)
    assert again.tare[3] == 0.05 and again.fingerprint() != bundled.fingerprint()
    np.testing.assert_array_equal(again.corners, bundled.corners)
