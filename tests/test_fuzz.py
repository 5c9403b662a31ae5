"""Thousands of random steps: HP in range, units inside the field, observations in bounds;
and the demos and response loaders against edited npy headers and zip structures (issue 24):
each refuses a bad file with a ValueError naming it, never another exception, and the demos
loader refuses a header claiming more bytes than its member holds before allocating."""

import contextlib
import functools
import io
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.lib import format as npy

from arena import ArenaConfig, VectorArena
from arena.observe import OBS_HIGH, OBS_LOW


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), action_seed=st.integers(0, 2**32 - 1),
       loadout=st.sampled_from([("Talons", None, "HealingGland"),
                                ("Pistol", None, "HealingGland"),
                                ("Cleavers", None, None)]),
       bias=st.integers(0, 4))
def test_random_play_keeps_every_invariant(seed, action_seed, loadout, bias):
    env = VectorArena(4, ArenaConfig(loadout=loadout), seed=seed)
    obs = env.reset()
    rng = np.random.default_rng(action_seed)
    limit = env.config.half_size - env.config.unit_radius + 1e-9
    for _ in range(160):
        acts = rng.integers(0, env.action_nvec, size=(env.num_agents, 5))
        acts[:, 0] = np.maximum(acts[:, 0], bias)  # some runs charge forward hard
        b = env.step(acts)
        st_ = env.state
        assert np.all((st_.hp >= 0) & (st_.hp <= 100))
        assert np.all(np.abs(st_.pos[:, :6]) <= limit)
        for arr in (b.obs, b.subrewards, b.rewards):
            assert np.all(np.isfinite(arr))
        assert np.all(b.obs >= OBS_LOW) and np.all(b.obs <= OBS_HIGH)
        assert np.all(b.action_mask.reshape(-1, 27)[:, [0, 5, 10, 15, 19]])
    assert obs.dtype == np.float32


# ---- the demos and response loaders against header-size and zip-structure attacks ---------
LOADERS = ("demos", "response")


@functools.cache
def _valid_archive(kind: str) -> bytes:
    """A small valid demonstrations file or response model, as bytes."""
    from arena.navigation import NavConfig, VectorNavigation
    from irl.demos import save_demos
    from irl.population import record_population
    from irl.response import ResponseModel
    from selfplay.policy import ContextualActorCritic

    with tempfile.TemporaryDirectory() as tmp:  # nothing left behind in the system's /tmp
        folder = Path(tmp)
        if kind == "demos":
            def factory(n: int) -> VectorNavigation:
                return VectorNavigation(n, NavConfig(dims=2, num_goals=2, max_steps=8))

            env = factory(1)
            pol = ContextualActorCritic(env.observation_size, 2, env.action_nvec, seed=0)
            pop = record_population(pol, factory, np.array([[0.3, 0.7]]), episodes=2, seed=0)
            return save_demos(folder / "d.npz", pop.trajectories).read_bytes()
        w = np.linspace(0, 1, 5)
        model = ResponseModel(np.column_stack([w, 1 - w]),
                              np.random.default_rng(0).normal(size=(5, 4, 2)), ("a", "b"),
                              "0" * 64, {"env": "X"}, degree=2)
        return model.save(folder / "r.npz").read_bytes()


def _load(kind: str, data: bytes, tmp: str) -> None:
    from irl.demos import load_demos
    from irl.response import load_response

    path = Path(tmp) / f"{kind}.npz"
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about duplicate names
        (load_demos if kind == "demos" else load_response)(path)


def _members(data: bytes) -> list[tuple[zipfile.ZipInfo, bytes]]:
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        return [(i, zf.read(i)) for i in zf.infolist()]


def _rebuild(members: list[tuple[str, bytes]], compression: int) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with zipfile.ZipFile(buf, "w", compression) as zf:
            for name, raw in members:
                zf.writestr(name, raw)
    return buf.getvalue()


def _with_shape(raw: bytes, shape: tuple[int, ...]) -> bytes:
    """An npy member whose header claims ``shape``, its data bytes unchanged."""
    f = io.BytesIO(raw)
    version = npy.read_magic(f)
    _, fortran, dtype = (npy.read_array_header_1_0 if version == (1, 0)
                         else npy.read_array_header_2_0)(f)
    head = io.BytesIO()
    npy.write_array_header_2_0(head, {"descr": npy.dtype_to_descr(dtype),
                                      "fortran_order": fortran, "shape": shape})
    return head.getvalue() + raw[f.tell():]


def _refused(kind: str, data: bytes, tmp: str) -> str:
    with pytest.raises(ValueError) as err:
        _load(kind, data, tmp)
    return str(err.value)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(LOADERS), member=st.integers(0, 20),
       shape=st.lists(st.integers(0, 10**9), min_size=1, max_size=4))
def test_a_header_claiming_any_shape_is_refused_before_allocating(kind, member, shape):
    """A header edited to claim (48, 10^9, 64) must not be allocated first: the demos
    loader refuses a claim beyond the member's bytes from the header alone; both loaders
    raise ValueError, never MemoryError."""
    members = _members(_valid_archive(kind))
    npys = [j for j, (i, _) in enumerate(members) if i.filename.endswith(".npy")]
    j = npys[member % len(npys)]
    raw = members[j][1]
    edited = _with_shape(raw, tuple(shape))
    f = io.BytesIO(edited)
    npy.read_magic(f)
    dtype = npy.read_array_header_2_0(f)[2]
    claimed, held = int(np.prod(shape, dtype=object)) * dtype.itemsize, len(edited) - f.tell()
    named = [(i.filename, edited if k == j else r) for k, (i, r) in enumerate(members)]
    archive = _rebuild(named, members[0][0].compress_type)
    with tempfile.TemporaryDirectory() as tmp:
        if kind == "demos" and claimed > held:
            assert f"claims shape {tuple(shape)}" in _refused(kind, archive, tmp)
        else:
            with contextlib.suppress(ValueError):  # refused, or a consistent edit loads
                _load(kind, archive, tmp)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(LOADERS), attack=st.sampled_from(
           ("truncate", "flip", "duplicate", "extra", "garbage_member", "method", "encrypted",
            "sizes")),
       where=st.floats(0, 1, exclude_max=True), value=st.integers(1, 255))
def test_zip_structure_attacks_give_a_value_error(kind, attack, where, value):
    good = _valid_archive(kind)
    members = _members(good)
    names = [(i.filename, r) for i, r in members]
    compression = members[0][0].compress_type
    data = bytearray(good)
    eocd = good.rfind(b"PK\x05\x06")
    central = good.rfind(b"PK\x01\x02", 0, eocd)  # the last member's central header
    if attack == "truncate":
        data = data[:int(where * len(good))]
    elif attack == "flip":
        data[int(where * len(good))] ^= value
    elif attack == "duplicate":
        data = bytearray(_rebuild([*names, names[int(where * len(names))]], compression))
    elif attack == "extra":
        data = bytearray(_rebuild([*names, ("evil.npy", b"\x93NUMPY")], compression))
    elif attack == "garbage_member":
        k = int(where * len(names))
        names[k] = (names[k][0], bytes([value]) * 64)
        data = bytearray(_rebuild(names, compression))
    elif attack == "method":  # compression method field of a central directory header
        data[central + 10:central + 12] = value.to_bytes(2, "little")
    elif attack == "encrypted":  # its general-purpose flags: bit 0, encrypted
        data[central + 8] |= 1
    elif attack == "sizes":  # its declared uncompressed size
        data[central + 24:central + 28] = (value * 2**23).to_bytes(4, "little")
    with tempfile.TemporaryDirectory() as tmp, contextlib.suppress(ValueError):
        _load(kind, bytes(data), tmp)  # loads, or is refused: never another exception


def test_the_demos_loader_names_what_it_found(tmp_path):
    assert "file is empty" in _refused("demos", b"", str(tmp_path))
    noise = np.random.default_rng(1).bytes(4096)
    assert "not a zip archive" in _refused("demos", noise, str(tmp_path))
    good = _valid_archive("demos")
    assert "truncated at byte 100" in _refused("demos", good[:100], str(tmp_path))
    members = _members(good)
    j = next(k for k, (i, _) in enumerate(members) if i.filename == "obs.npy")
    for shape in ((48, 10**9, 64), (48, 100000, 64)):
        named = [(i.filename, _with_shape(r, shape) if k == j else r)
                 for k, (i, r) in enumerate(members)]
        said = _refused("demos", _rebuild(named, members[0][0].compress_type), str(tmp_path))
        assert f"claims shape {shape}" in said and "truncated or corrupt" in said
