"""The DEM solver as a program: bad input, determinism, resume, blow-ups, the state file."""

import math

import numpy as np
import pytest

from drumpiv.dem import solver as dem
from drumpiv.dem.solver import DemBlowUp, DemConfig, quick_theta_deg, run_drum, validate_config
from drumpiv.dem.states import read_checkpoint, read_states
from drumpiv.errors import InputError

TINY = dict(drum_radius_grains=8, duration_s=0.1, omega_rad_s=1.0, seed=4)


@pytest.mark.parametrize(
    "changes, words",
    [
        ({"eta": 1.0}, "eta"),
        ({"eta": -0.1}, "eta"),
        ({"omega_rad_s": -1.0}, ">= 0"),
        ({"fill": 0.95}, "fill"),
        ({"fill": 0.0}, "fill"),
        ({"drum_radius_grains": 3}, "too small"),
        ({"dt_s": 1e-2}, "unstable"),
        ({"steps_per_period": 3}, "unstable"),
        ({"rotation": "up"}, "rotation"),
    ],
)
def test_impossible_parameters_are_refused_with_the_reason(changes, words, tmp_path):
    cfg = DemConfig(**{**TINY, **changes})
    with pytest.raises(InputError, match=words):
        validate_config(cfg)
    with pytest.raises(InputError):
        run_drum(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()  # refused before anything ran


def test_time_step_from_stiffness_and_smallest_effective_mass():
    disk = DemConfig(eta=0.0)
    cross = DemConfig(eta=0.9)
    kn = 1000.0
    dt_d, per_d = dem.stable_time_step(disk, kn)
    dt_c, per_c = dem.stable_time_step(cross, kn)
    m = disk.density_disk_kg_m2 * math.pi * (0.8 * disk.r_mean_m) ** 2
    assert per_d == pytest.approx(2 * math.pi * math.sqrt(0.5 * m / kn), rel=1e-9)
    assert dt_d == pytest.approx(per_d / 50)
    # thin arms: a tip hit sideways has an effective mass well below m
    assert dt_c < 0.6 * dt_d
    # the stiffness keeps the static overlap at the target fraction of d
    cfg = DemConfig(eta=0.0, drum_radius_grains=40)
    kn = dem.stiffness_for_overlap(cfg)
    n = dem.number_density_estimate(0.0, cfg.r_mean_m)
    p_bottom = n * cfg.density_disk_kg_m2 * math.pi * cfg.r_mean_m**2 * 9.81 * cfg.R_m
    assert p_bottom * cfg.d_m / kn == pytest.approx(0.01 * cfg.d_m, rel=1e-9)


def test_bed_depth_of_half_a_drum_is_the_radius():
    assert dem.bed_depth(0.5, 2.0) == pytest.approx(2.0, rel=1e-9)
    assert dem.bed_depth(0.25, 1.0) < 1.0


def _arrays(path):
    with read_states(path) as ds:
        return {k: ds[k].values.copy() for k in ("x_m", "y_m", "angle_rad", "vx_m_s", "M_xy",
                                                "time_s")}


def test_same_seed_same_run_and_the_state_file_format(tmp_path):
    cfg = DemConfig(eta=0.5, **TINY)
    a = run_drum(cfg, tmp_path / "a")
    b = run_drum(cfg, tmp_path / "b")
    A, B = _arrays(a.states_path), _arrays(b.states_path)
    for k in A:
        np.testing.assert_array_equal(A[k], B[k])
    assert a.n_steps == b.n_steps > a.n_fill_steps > 0
    with read_states(a.states_path) as ds:
        assert ds.sizes["time"] == 6 and ds.sizes["grain"] == a.n_grains
        for v in ("x_m", "y_m", "angle_rad", "vx_m_s", "vy_m_s", "omega_rad_s", "M_xx",
                  "M_xy", "M_yx", "M_yy", "n_contacts", "radius_m", "r0_m", "mass_kg",
                  "inertia_kg_m2", "drum_angle_rad"):
            assert v in ds.variables and "units" in ds[v].attrs
        for k in ("eta", "omega_rad_s", "rotation", "R_m", "g_m_s2", "mu_gg", "mu_gw",
                  "restitution", "kn_N_m", "dt_s", "density_kg_m2", "seed", "fill",
                  "r_mean_m"):
            assert k in ds.attrs
        np.testing.assert_allclose(ds["time_s"].values, np.arange(1, 7) / 60.0)
        # cw as the camera sees it (Y up): the drum angle decreases
        assert ds["drum_angle_rad"].values[-1] == pytest.approx(-1.0 * 6 / 60.0)
        assert np.all(np.hypot(ds["x_m"], ds["y_m"]) < ds.attrs["R_m"])
    c = run_drum(DemConfig(eta=0.5, **{**TINY, "seed": 5}), tmp_path / "c")
    assert not np.array_equal(_arrays(c.states_path)["x_m"][-1][:10], A["x_m"][-1][:10])


def test_resume_continues_bit_for_bit(tmp_path):
    cfg = DemConfig(eta=0.0, **{**TINY, "duration_s": 0.2})
    full = run_drum(cfg, tmp_path / "full")

    calls = {"n": 0}

    def stop_after_five(phase, info):
        if phase == "rotating":
            calls["n"] += 1
            if calls["n"] == 5:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_drum(cfg, tmp_path / "cut", progress=stop_after_five, checkpoint_every_s=0.0)
    _, meta = read_checkpoint(tmp_path / "cut" / "checkpoint.npz")
    assert 0 < meta["n_saved"] < 12
    resumed = run_drum(cfg, tmp_path / "cut", resume=True)
    assert resumed.resumed
    F, C = _arrays(full.states_path), _arrays(resumed.states_path)
    for k in F:
        np.testing.assert_array_equal(F[k], C[k])
    assert resumed.n_steps == full.n_steps
    with pytest.raises(InputError, match="different configuration"):
        run_drum(DemConfig(eta=0.0, **{**TINY, "duration_s": 0.3}), tmp_path / "cut",
                 resume=True)


def test_a_checkpoint_from_before_the_fill_method_still_resumes():
    """Checkpoints written before DemConfig had ``fill_method`` were filled by rain: they
    resume (the six 150 r runs may have been started by older code)."""
    import json

    from drumpiv.dem.solver import _config_json, _same_config

    cfg = DemConfig(eta=0.0, **TINY)
    old = json.loads(_config_json(cfg))
    old.pop("fill_method")
    assert _same_config(json.dumps(old, sort_keys=True), cfg)
    other = DemConfig(eta=0.0, **{**TINY, "fill_method": "layers"})
    assert not _same_config(json.dumps(old, sort_keys=True), other)
    assert not _same_config(None, cfg)


def test_a_blow_up_stops_with_a_message_and_keeps_the_last_good_checkpoint(tmp_path,
                                                                           monkeypatch):
    cfg = DemConfig(eta=0.0, **TINY)
    real = dem.DemSystem.check_sane
    calls = {"n": 0}

    def sane_then_nan(self):
        if self.omega_wall != 0:  # the drum turns: break the state after 3 good ones
            calls["n"] += 1
            if calls["n"] > 3:
                self.x[0] = np.nan
        return real(self)

    monkeypatch.setattr(dem.DemSystem, "check_sane", sane_then_nan)
    with pytest.raises(DemBlowUp, match="blew up.*NaN.*checkpoint"):
        run_drum(cfg, tmp_path / "run", checkpoint_every_s=0.0)
    arrays, meta = read_checkpoint(tmp_path / "run" / "checkpoint.npz")
    assert np.all(np.isfinite(arrays["x"])) and meta["n_saved"] == 3
    with read_states(tmp_path / "run" / "dem.nc") as ds:
        assert ds.sizes["time"] == 3 and np.all(np.isfinite(ds["x_m"].values))


@pytest.mark.slow
def test_theta_grows_from_disks_to_thin_crosses(tmp_path):
    """A 20 r̄ drum at 10 rpm (~160 disks, ~360 crosses): several minutes on a shared core.

    Measured: 23.6 ± 5.3° (disks) against 32.8 ± 5.6° (η = 0.9) over the first revolution.
    A 12 r̄ drum is too small to tell them apart reliably (±10° avalanches), hence slow.
    """
    thetas = {}
    for eta in (0.0, 0.9):
        cfg = DemConfig(eta=eta, drum_radius_grains=20, omega_rad_s=10 * 2 * math.pi / 60,
                        revolutions=0.8, seed=1, save_every_s=0.05)
        info = run_drum(cfg, tmp_path / f"eta{eta}")
        with read_states(info.states_path) as ds:
            late = ds["time_s"].values > 0.3 * 6.0  # from 0.3 revolution on
            th = [quick_theta_deg(ds["x_m"][k].values, ds["y_m"][k].values, cfg.R_m,
                                  cfg.r_mean_m) for k in np.nonzero(late)[0]]
        thetas[eta] = float(np.nanmean(th))
    assert 12 < thetas[0.0] < 35
    assert thetas[0.9] > thetas[0.0] + 4


# --- both cores: the chunked force sums ---------------------------------------------------


def _settled_tiny(eta, n_chunks, **kw):
    return dem.fill_drum(DemConfig(eta=eta, **{**TINY, **kw}), n_chunks=n_chunks)


def _copy(sysm, n_chunks=None, pair_capacity=None):
    d = sysm.state_arrays()
    if n_chunks is not None:
        d["s_n_chunks"] = np.asarray(n_chunks)
    if pair_capacity is not None:
        d["pair_capacity"] = np.int64(pair_capacity)
    return dem.DemSystem.from_state_arrays(d)


@pytest.mark.parametrize("eta", [0.0, 0.9])
def test_chunked_forces_are_the_serial_sums_in_another_order(eta, monkeypatch):
    """Chunks change only the order of the additions: forces equal to rounding, and the
    same chunk count gives the same bits whatever the threads."""
    import numba

    monkeypatch.setattr(dem, "SERIAL_BELOW_GRAINS", 0)  # this small drum on the threads too

    base = _settled_tiny(eta, 1)
    base.omega_wall = -1.0
    base.advance(50)
    one, three = _copy(base, 1), _copy(base, 3)
    one.rebuild()
    three.rebuild()
    f1 = np.concatenate([one._arrays[k][: one.n] for k in ("fx", "fy", "tq")])
    f3 = np.concatenate([three._arrays[k][: three.n] for k in ("fx", "fy", "tq")])
    scale = np.abs(f1).max()
    assert np.abs(f3 - f1).max() < 1e-12 * scale
    assert three.n_contacts.sum() == one.n_contacts.sum() > 0
    np.testing.assert_allclose(three.moment_tensor, one.moment_tensor, rtol=0,
                               atol=1e-12 * np.abs(one.moment_tensor).max())
    # three chunks on one thread and on the pool: the same numbers
    runs = []
    for threads in (1, numba.config.NUMBA_NUM_THREADS):
        s = _copy(base, 3)
        with_threads = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            s.advance(200, record=True)
        finally:
            numba.set_num_threads(with_threads)
        runs.append(np.concatenate([s.x, s.vx, s.w, s.moment_tensor.ravel()]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_full_pair_list_mid_step_gives_the_same_run():
    """The list is rebuilt after the drift; when it overflows there, the step is finished
    after the arrays grow: same numbers as with room to spare."""
    base = _settled_tiny(0.0, 2)
    base.omega_wall = -1.0
    roomy = _copy(base)
    tight = _copy(base, pair_capacity=int(base._arrays["npairs"][0]))
    assert tight._arrays["pair_i"].size == int(base._arrays["npairs"][0])
    roomy.advance(3000)
    tight.advance(3000)
    assert tight._arrays["pair_i"].size > int(base._arrays["npairs"][0])  # it grew
    assert tight.n_steps == roomy.n_steps
    for k in ("x", "y", "vx", "vy", "w"):
        np.testing.assert_array_equal(getattr(tight, k), getattr(roomy, k))


def test_resume_on_other_threads_keeps_the_chunks_and_the_bits(tmp_path):
    import numba

    cfg = DemConfig(eta=0.5, **{**TINY, "duration_s": 0.15})
    full = run_drum(cfg, tmp_path / "full", threads=2)
    assert full.n_chunks == 2
    calls = {"n": 0}

    def stop_after_four(phase, info):
        if phase == "rotating":
            calls["n"] += 1
            if calls["n"] == 4:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_drum(cfg, tmp_path / "cut", progress=stop_after_four, checkpoint_every_s=0.0,
                 threads=2)
    before = numba.get_num_threads()
    resumed = run_drum(cfg, tmp_path / "cut", resume=True, threads=1)
    assert resumed.resumed and resumed.n_chunks == 2 and resumed.n_threads == 1
    # and the process's threads are given back: a later new run (another test) gets the
    # chunks of the machine, not the 1 left here (issue #22: a test failed only after this one)
    assert numba.get_num_threads() == before
    F, C = _arrays(full.states_path), _arrays(resumed.states_path)
    for k in F:
        np.testing.assert_array_equal(F[k], C[k])


def test_resume_after_a_kill_that_left_the_states_file_unreadable(tmp_path):
    """A process killed while appending can leave dem.nc unreadable: resuming uses the copy
    made at the checkpoint (same states as the uninterrupted run); with no copy either, the
    run goes on from the checkpoint in a new file and says what was lost."""
    cfg = DemConfig(eta=0.0, **{**TINY, "duration_s": 0.2})
    full = run_drum(cfg, tmp_path / "full")
    F = _arrays(full.states_path)
    for case in ("copy", "nothing"):
        def stop_after_five(phase, info, calls={"n": 0}):  # noqa: B006  one per case
            if phase == "rotating":
                calls["n"] += 1
                if calls["n"] == 5:
                    raise KeyboardInterrupt

        cut = tmp_path / case
        with pytest.raises(KeyboardInterrupt):
            run_drum(cfg, cut, progress=stop_after_five, checkpoint_every_s=0.0)
        (cut / "dem.nc").write_bytes(b"\x89HDF\r\n garbage of a killed writer")
        if case == "nothing":
            (cut / dem.STATES_BACKUP_FILE).unlink()
            with pytest.warns(UserWarning, match="lost"):
                resumed = run_drum(cfg, cut, resume=True)
        else:
            resumed = run_drum(cfg, cut, resume=True)
        C = _arrays(resumed.states_path)
        n = C["x_m"].shape[0]
        assert n == F["x_m"].shape[0] if case == "copy" else 0 < n < F["x_m"].shape[0]
        for k in F:  # the states there are, bit for bit those of the uninterrupted run
            np.testing.assert_array_equal(F[k][-n:], C[k])
        with read_states(resumed.states_path) as ds:
            assert ("states_lost_before_s" in ds.attrs) == (case == "nothing")


# --- the filling, checkpointed (issue 21) ------------------------------------------------


@pytest.mark.parametrize("method", ["rain", "layers"])
def test_a_filling_stopped_at_a_checkpoint_resumes_bit_for_bit(method, tmp_path):
    """A run stopped while filling resumes from the fill's checkpoint: the same deposit and
    the same rotation, bit for bit, as the run made in one go."""
    # crosses in a small drum: "rain" needs several batches (a stop between two of them)
    cfg = DemConfig(eta=0.9, fill_method=method, **{**TINY, "duration_s": 0.05})
    full = run_drum(cfg, tmp_path / "full")
    fill_calls = {"n": 0}

    def stop_in_the_filling(phase, info):
        if phase == "filling":
            fill_calls["n"] += 1
            if fill_calls["n"] == 4:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_drum(cfg, tmp_path / "cut", progress=stop_in_the_filling, checkpoint_every_s=0.0)
    arrays, meta = read_checkpoint(tmp_path / "cut" / "checkpoint.npz")
    assert meta["phase"] == "fill" and meta["fill_stage"] != "done"
    assert not (tmp_path / "cut" / "dem.nc").exists()  # nothing turned yet
    seen = []
    resumed = run_drum(cfg, tmp_path / "cut", resume=True,
                       progress=lambda phase, info: seen.append((phase, info)))
    assert resumed.resumed
    assert resumed.n_fill_steps == full.n_fill_steps and resumed.n_steps == full.n_steps
    assert resumed.n_grains == full.n_grains
    F, C = _arrays(full.states_path), _arrays(resumed.states_path)
    for k in F:
        np.testing.assert_array_equal(F[k], C[k])
    fill_info = [i for p, i in seen if p == "filling"]
    assert fill_info and {"stage", "n_placed", "n_total", "wall_s"} <= set(fill_info[-1])
    rot_info = [i for p, i in seen if p == "rotating"][-1]
    assert {"particle_steps_per_s", "eta_s", "revolutions_total"} <= set(rot_info)


def test_the_fill_in_steps_is_the_fill_in_one_go():
    """fill_drum is fill_steps run through; a state restored between two chunks goes on to
    the same deposit (what the run's checkpoint relies on)."""
    cfg = DemConfig(eta=0.5, **TINY)
    one = dem.fill_drum(cfg, n_chunks=1)
    gen = dem.fill_steps(cfg, n_chunks=1)
    for _ in range(3):
        sysm, fs = next(gen)
    arrays = {**sysm.state_arrays(), **fs.arrays()}
    meta = fs.meta()
    fs2 = dem.FillState.from_checkpoint(arrays, meta)
    sys2 = dem.DemSystem.from_state_arrays(
        {k: v for k, v in arrays.items() if not k.startswith("fill_")})
    for sysm2, fs_end in dem.fill_steps(cfg, state=fs2, system=sys2):  # noqa: B007
        pass  # run to the end: the last state is the filled drum
    assert fs_end.stage == "done"
    for k in ("x", "y", "angle", "vx", "w"):
        np.testing.assert_array_equal(getattr(sysm2, k), getattr(one, k))
