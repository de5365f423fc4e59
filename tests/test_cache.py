"""The user cache (riapc.store.cache) and the references kept in it (riapc.model.refcache, docs/cache.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from riapc.model import ik, refcache, robots, trajectory
from riapc.store import cache

FIELDS = ("t", "q", "qd", "qdd", "tau", "waypoints")


@pytest.fixture(scope="module")
def puma() -> pin.Model:
    return robots.puma560()


@pytest.fixture
def solves(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """How many IK problems pick_and_place solved (0: the reference came from the cache)."""
    calls: list[int] = []
    real = ik.FrameIK.solve

    def counted(self, *args, **kwargs):
        calls.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ik.FrameIK, "solve", counted)
    return calls


def short_path(model: pin.Model, **changes) -> trajectory.Reference:
    """The default points on a short schedule (~200 samples): the same code as the default path."""
    w, _, _ = trajectory.puma560_waypoints(model)
    kwargs = dict(waypoints=w, segment_time=0.3, dwell=0.05, h=0.005)
    kwargs.update(changes)
    return trajectory.pick_and_place(model, **kwargs)


def same_bits(a: trajectory.Reference, b: trajectory.Reference) -> bool:
    return a.h == b.h and all(getattr(a, f).shape == getattr(b, f).shape and getattr(a, f).tobytes() == getattr(b, f).tobytes()
                              for f in FIELDS)


def entries(d: Path) -> list[Path]:
    return sorted((d / refcache.KIND).glob("*.bin")) if (d / refcache.KIND).is_dir() else []


def test_hit_equals_recomputation_bit_for_bit(puma, cache_dir, solves, monkeypatch) -> None:
    monkeypatch.setenv(cache.ENV_OFF, "1")
    fresh = short_path(puma)
    assert solves and not entries(cache_dir)  # off: computed, nothing written
    monkeypatch.delenv(cache.ENV_OFF)
    stored = short_path(puma)
    assert len(entries(cache_dir)) == 1 and same_bits(stored, fresh)
    solves.clear()
    hit = short_path(puma)
    assert not solves, "the second call solved IK again instead of reading the cache"
    assert same_bits(hit, fresh) and hit is not stored
    assert not hit.q.flags.writeable  # a Reference as any other


def _flip_payload_byte(raw: bytes) -> bytes:
    b = bytearray(raw)
    b[-100] ^= 0x01  # the last bit of one float: still a finite number, still the right length
    return bytes(b)


def _change_shape(raw: bytes) -> bytes:  # a header edit that keeps the payload's length
    head_end = raw.index(b"\n", len(b"riapc-cache 1\n"))
    head = raw[:head_end].replace(b'"name": "q", "shape": [', b'"name": "q", "shape": [1, ', 1)
    return head + raw[head_end:]


CORRUPTIONS = {
    "one payload bit": _flip_payload_byte,
    "truncated": lambda raw: raw[: len(raw) // 2],
    "empty": lambda raw: b"",
    "header shape": _change_shape,
    "not ours": lambda raw: b"PK\x03\x04" + raw[4:],
    "garbage header": lambda raw: raw[:14] + b"\xff\xfe{" + raw[17:],
}


@pytest.mark.parametrize("how", list(CORRUPTIONS), ids=list(CORRUPTIONS))
def test_corrupt_file_is_recomputed(puma, cache_dir, solves, how) -> None:
    good = short_path(puma)
    (path,) = entries(cache_dir)
    path.write_bytes(CORRUPTIONS[how](path.read_bytes()))
    solves.clear()
    again = short_path(puma)
    assert solves, "a corrupt file was trusted"
    assert same_bits(again, good)
    solves.clear()
    short_path(puma)  # the recomputation replaced the file with a good one
    assert not solves


def test_foreign_file_is_recomputed(puma, cache_dir, solves) -> None:
    """A valid entry of other inputs under this key's name (a copied or renamed file) is not used."""
    short_path(puma, h=0.004)
    short_path(puma)
    a, b = entries(cache_dir)
    a.write_bytes(b.read_bytes())
    solves.clear()
    short_path(puma)
    short_path(puma, h=0.004)
    assert solves  # one of the two names holds the other's file, which says so in its header


CHANGES = {
    "h": dict(h=0.0049),
    "dwell": dict(dwell=[0.05, 0.05, 0.05, 0.05, 0.06]),
    "segment_time": dict(segment_time=0.31),
    "closed": dict(closed=False, dwell=0.05),
    "rotation": dict(rotation=pin.rpy.rpyToMatrix(0.0, 0.0, 1e-3) @ trajectory.puma560_waypoints(robots.puma560())[1]),
    "seed": dict(q_seed=np.deg2rad(trajectory.PUMA560_Q_SEED_DEG) + 1e-3),
}


@pytest.mark.parametrize("change", list(CHANGES), ids=list(CHANGES))
def test_changed_input_misses(puma, cache_dir, solves, change) -> None:
    short_path(puma)
    solves.clear()
    changed = short_path(puma, **CHANGES[change])
    assert solves, f"a changed {change} reused the old reference"
    assert len(entries(cache_dir)) == 2
    solves.clear()
    assert same_bits(short_path(puma, **CHANGES[change]), changed) and not solves


def test_changed_point_by_one_ulp_and_changed_arm_miss(puma, cache_dir, solves) -> None:
    w = trajectory.puma560_waypoints(puma)[0]
    short_path(puma)
    moved = w.copy()
    moved[1, 2] = np.nextafter(moved[1, 2], np.inf)
    solves.clear()
    short_path(puma, waypoints=moved)
    assert solves
    heavier = robots.puma560()
    heavier.armature[0] *= 1.01  # only the torques change, and the key sees it
    solves.clear()
    short_path(heavier, waypoints=w)
    assert solves and len(entries(cache_dir)) == 3


def test_unwritable_cache_is_skipped(puma, tmp_path, monkeypatch, solves) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv(cache.ENV_DIR, str(blocker / "cache"))  # a folder under a file: cannot be created
    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    first = short_path(puma)
    solves.clear()
    assert same_bits(short_path(puma), first) and solves


def test_cache_dir_order(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv(cache.ENV_DIR, raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "riapc"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/dir")  # invalid under the XDG spec: ignored
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "riapc"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "riapc"
    monkeypatch.setenv(cache.ENV_DIR, str(tmp_path / "mine"))
    assert cache.cache_dir() == tmp_path / "mine"
    monkeypatch.setenv(cache.ENV_OFF, "0")
    assert cache.enabled() and cache.cache_dir() == tmp_path / "mine"
    monkeypatch.setenv(cache.ENV_OFF, "yes")
    assert not cache.enabled() and cache.cache_dir() is None
    assert cache.load("reference", "0" * 64) is None and cache.store("reference", "0" * 64, {}) is None


def test_key_is_unambiguous() -> None:
    k = cache.key
    assert k(1) != k("1") != k(1.0) != k(True)
    assert k(0.0) != k(-0.0)  # by the bits
    assert k([1, 2], 3) != k([1, [2, 3]]) != k(1, 2, 3)
    assert k(np.zeros(4)) != k(np.zeros((2, 2))) != k(np.zeros(4, dtype=np.int64))
    assert k({"a": 1, "b": 2}) == k({"b": 2, "a": 1}) != k({"a": 2, "b": 1})
    assert len(k()) == 64 and k() == k()
    with pytest.raises(TypeError):
        k(object())
    with pytest.raises(ValueError):
        cache.path_of("reference", "../../etc/passwd")


def test_key_covers_the_library_versions(monkeypatch) -> None:
    """Every kind's key changes with numpy's, SciPy's or Pinocchio's version (their arithmetic is in the results)."""
    import pinocchio
    import scipy

    before = cache.key("any kind")
    for module in (np, scipy, pinocchio):
        with monkeypatch.context() as m:
            m.setattr(module, "__version__", "0.0.1-other")
            assert cache.key("any kind") != before
    assert cache.key("any kind") == before


def test_round_trip_of_arrays(cache_dir) -> None:
    key = cache.key("test")
    arrays = {"a": np.arange(6.0).reshape(2, 3), "i": np.arange(4, dtype=np.int64), "empty": np.zeros((0, 3))}
    path = cache.store("test", key, arrays)
    assert path is not None and path.parent == cache_dir / "test"
    back = cache.load("test", key)
    assert back is not None and list(back) == list(arrays)
    for name, a in arrays.items():
        assert back[name].dtype == a.dtype and back[name].shape == a.shape and np.array_equal(back[name], a)
    assert cache.load("other", key) is None  # the kind is part of the name and the header
    with pytest.raises(TypeError):
        cache.store("test", key, {"f": np.zeros(2, dtype=np.float32)})


def test_no_source_to_hash_caches_nothing(puma, cache_dir, solves, monkeypatch) -> None:
    """Without the algorithm's source (a zipped install) there is no safe key: computed every time."""
    monkeypatch.setattr(refcache, "_source_digest", lambda: None)
    first = short_path(puma)
    solves.clear()
    assert same_bits(short_path(puma), first) and solves and not entries(cache_dir)


def _stamped(folder: Path) -> bool:
    return (folder / "stamp").is_file()


def test_install_entry_keeps_an_entry_put_there_during_its_build(tmp_path) -> None:
    """A builder without the lock (no fcntl) that finishes first: its entry checks, so it is kept, not
    deleted and replaced (the stamp is checked again before any deletion)."""
    entry = tmp_path / ("a" * 64)

    def build(tmp: Path) -> None:
        (tmp / "stamp").write_text("mine")
        entry.mkdir()
        (entry / "stamp").write_text("theirs")  # the other builder's rename lands meanwhile

    assert cache.install_entry(entry, _stamped, build, keep=4, max_age_s=1.0) is False
    assert (entry / "stamp").read_text() == "theirs" and [p.name for p in tmp_path.iterdir()] == [entry.name]
    assert cache.install_entry(entry, _stamped, build, keep=4, max_age_s=1.0) is False  # found: no build


def test_install_entry_replaces_a_failed_entry_and_leaves_no_temporary(tmp_path) -> None:
    entry = tmp_path / ("b" * 64)
    entry.mkdir()
    (entry / "half").write_text("")  # no stamp: a failed entry
    assert cache.install_entry(entry, _stamped, lambda tmp: (tmp / "stamp").write_text("new"), keep=4,
                               max_age_s=1.0) is True
    assert sorted(p.name for p in entry.iterdir()) == ["stamp"] and [p.name for p in tmp_path.iterdir()] == [entry.name]
    with pytest.raises(RuntimeError, match="fails its own check"):
        cache.install_entry(tmp_path / ("c" * 64), _stamped, lambda tmp: None, keep=4, max_age_s=1.0)
    assert [p.name for p in tmp_path.iterdir()] == [entry.name]


def test_prune_leaves_an_entry_whose_lock_is_held(tmp_path) -> None:
    """An old entry that another holder has locked (building or checking it) is not deleted under it."""
    import os
    import time

    pytest.importorskip("fcntl")
    old = time.time() - 100.0
    names = [f"{i:064x}" for i in range(3)]
    for name in names:
        (tmp_path / name).mkdir()
        os.utime(tmp_path / name, (old, old))
    with cache.entry_lock(tmp_path / names[0]) as held:  # flock: a second open file is another holder
        assert held
        cache.prune_entries(tmp_path, keep=0, max_age_s=10.0)
        assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == [names[0]]
    assert list(tmp_path.iterdir()) == [tmp_path / names[0]]  # the lock file is gone with its release
