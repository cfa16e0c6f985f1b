"""The Python API against independent references: closed forms, the model's own identities,
round trips, the callback and interruption contracts."""
import _thread
import inspect
import signal
import threading
import time

import numpy as np
import pytest

import delan
from conftest import DATA


@pytest.fixture(scope="module")
def data():
    return delan.Dataset.from_npz(DATA)


@pytest.fixture(scope="module")
def model(data):
    train, _ = data.split(test=["e", "q", "v"])
    return delan.train(train, epochs=3, width=16, dtype="f64", seed=0, prior="energy")


def test_dataset_attributes_and_splits(data):
    assert data.n_dof == 2 and len(data.labels) == 20
    n = len(data)
    for f in ("q", "qd", "qdd", "tau"):
        assert getattr(data, f).shape == (n, 2)
    train, test = data.split(test=["e", "q", "v"])
    assert sorted(test.labels) == ["e", "q", "v"] and len(train) + len(test) == n
    head, tail = data.split(test_tail=0.2)
    assert len(head) + len(tail) == n
    # Every trajectory's last fifth, in time order: the tail starts where its head ends.
    np.testing.assert_array_equal(np.vstack([head.q, tail.q]).shape, data.q.shape)
    assert tail.labels[0].startswith(data.labels[0] + "[")
    with pytest.raises(ValueError):
        data.split()


def test_from_arrays_estimates_qdd_like_import():
    # q = sin(w t): qd, qdd known in closed form; the Savitzky-Golay estimate (0.1 s window)
    # of qdd matches -w^2 sin(w t) away from the ends, to 0.1 % of its amplitude (4).
    rate = 500.0
    t = np.arange(1000) / rate
    w = np.array([1.0, 2.0])
    q = np.sin(np.outer(t, w))
    qd = np.cos(np.outer(t, w)) * w
    qdd = -np.sin(np.outer(t, w)) * w**2
    ds = delan.Dataset.from_arrays(q, qd, tau=q.copy(), rate_hz=rate)
    err = np.max(np.abs(ds.qdd[50:-50] - qdd[50:-50]))
    assert err < 4e-3, err
    # Given qdd is kept as it is; several trajectories with labels.
    two = delan.Dataset.from_arrays([q, q[:500]], [qd, qd[:500]], [q, q[:500]], qdd=[qdd, qdd[:500]], labels=["x", "y"])
    assert two.labels == ["x", "y"] and len(two) == 1500
    np.testing.assert_array_equal(two.qdd[:1000], qdd)


def test_from_csv_reads_like_from_arrays(tmp_path):
    t = np.arange(300) / 100.0
    q = np.stack([np.sin(t), np.cos(2 * t)], axis=1)
    qd = np.stack([np.cos(t), -2 * np.sin(2 * t)], axis=1)
    tau = 3 * q
    np.savetxt(tmp_path / "run1.csv", np.hstack([t[:, None], q, qd, tau]), delimiter=",")
    ds = delan.Dataset.from_csv(str(tmp_path / "run1.csv"), "t=0,q=1:3,qd=3:5,tau=5:7")
    assert ds.labels == ["run1"]
    same = delan.Dataset.from_arrays(q, qd, tau, rate_hz=100.0)
    np.testing.assert_allclose(ds.q, q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ds.qdd, same.qdd, rtol=1e-9, atol=1e-9)


def test_dataset_npz_round_trip(tmp_path, data):
    data.save_npz(tmp_path / "d.npz")
    back = delan.Dataset.from_npz(tmp_path / "d.npz")
    assert back.labels == data.labels
    for f in ("q", "qd", "qdd", "tau"):
        np.testing.assert_array_equal(getattr(back, f), getattr(data, f))
    # An existing file is replaced only with force=True, and the file a dataset was read
    # from never (delan import's output rules).
    with pytest.raises(OSError, match="force=True"):
        data.save_npz(tmp_path / "d.npz")
    data.save_npz(tmp_path / "d.npz", force=True)
    with pytest.raises(OSError, match="is an input"):
        back.save_npz(tmp_path / "d.npz", force=True)
    with pytest.raises(OSError, match="directory"):
        data.save_npz(tmp_path, force=True)


def test_decompose_mass_matrix_energy_forward(model, data):
    q, qd, qdd = data.q[:50], data.qd[:50], data.qdd[:50]
    d = model.decompose(q, qd, qdd)
    np.testing.assert_allclose(d["inertial"] + d["coriolis"] + d["gravity"], d["torque"], atol=1e-12)
    np.testing.assert_allclose(d["torque"], model.inverse(q, qd, qdd), atol=1e-12)
    H = model.mass_matrix(q)
    assert H.shape == (50, 2, 2)
    np.testing.assert_allclose(H, np.transpose(H, (0, 2, 1)), atol=1e-14)
    assert np.all(np.linalg.eigvalsh(H) > 0)
    # H qdd is the inertial term; T = 1/2 qd^T H qd.
    np.testing.assert_allclose(np.einsum("bij,bj->bi", H, qdd), d["inertial"], atol=1e-10)
    e = model.energy(q, qd)
    np.testing.assert_allclose(e["kinetic"], 0.5 * np.einsum("bi,bij,bj->b", qd, H, qd), rtol=1e-10)
    np.testing.assert_allclose(e["total"], e["kinetic"] + e["potential"], rtol=1e-12)
    # forward inverts inverse.
    np.testing.assert_allclose(model.forward(q, qd, d["torque"]), qdd, atol=1e-8)


def test_rollout_integrates_the_forward_model(model, data):
    # One explicit-Euler step is q + dt qd, qd + dt forward(q, qd, tau), by definition.
    q, qd, tau = data.q[:4], data.qd[:4], data.tau[:4]
    dt = 0.04
    qs, qds = model.rollout(q, qd, tau[None], dt, integrator="euler")
    assert qs.shape == (2, 4, 2) and qds.shape == (2, 4, 2)
    np.testing.assert_array_equal(qs[0], q)
    np.testing.assert_allclose(qs[1], q + dt * qd, atol=1e-15)
    np.testing.assert_allclose(qds[1], qd + dt * model.forward(q, qd, tau), atol=1e-12)
    # One state with a (T, n) torque sequence; RK4 by default; a bad shape is a ValueError.
    taus = data.tau[:5]
    one_q, one_qd = model.rollout(q[0], qd[0], taus, dt)
    assert one_q.shape == (6, 2)
    batch_q, _ = model.rollout(q[:1], qd[:1], taus[:, None, :], dt, integrator="rk4")
    np.testing.assert_allclose(one_q, batch_q[:, 0], atol=1e-14)
    with pytest.raises(ValueError, match="tau"):
        model.rollout(q, qd, tau, dt)
    with pytest.raises(ValueError, match="integrator"):
        model.rollout(q, qd, tau[None], dt, integrator="leapfrog")


def test_canonical_rollout_of_a_hamiltonian_prior(data, model):
    # The structured Hamiltonian prior: p = M(q) qd, qd = dH/dp inverts it, and one
    # explicit-Euler step on (q, p) is q + dt dH/dp, p + dt (tau - dH/dq) with dH/dp = qd.
    train, _ = data.split(test=["e", "q", "v"])
    hnn = delan.train(train, epochs=2, width=16, dtype="f64", seed=0, prior="hamiltonian")
    q, qd, tau = data.q[:4], data.qd[:4], data.tau[:4]
    p = hnn.momentum(q, qd)
    m = hnn.mass_matrix(q)
    np.testing.assert_allclose(p, np.einsum("bij,bj->bi", m, qd), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(hnn.velocity(q, p), qd, rtol=1e-9, atol=1e-12)
    dt = 0.01
    qs, ps = hnn.rollout_canonical(q, p, tau[None], dt, integrator="euler")
    assert qs.shape == (2, 4, 2) and ps.shape == (2, 4, 2)
    np.testing.assert_allclose(qs[1], q + dt * qd, rtol=1e-9, atol=1e-12)
    # Many small RK4 steps on (q, p) and on (q, qd) integrate one motion.
    taus = np.tile(tau[:1], (200, 1))
    cq, cp = hnn.rollout_canonical(q[0], p[0], taus, 1e-3)
    vq, vqd = hnn.rollout(q[0], qd[0], taus, 1e-3)
    np.testing.assert_allclose(cq, vq, atol=1e-9)
    np.testing.assert_allclose(hnn.velocity(cq[-1:], cp[-1:])[0], vqd[-1], atol=1e-8)
    # A model without H(q, p) is refused by name.
    with pytest.raises(ValueError, match="no Hamiltonian"):
        model.momentum(q, qd)
    with pytest.raises(ValueError, match="tau"):
        hnn.rollout_canonical(q, p, tau, dt)


def test_forward_fit_is_a_keyword(data):
    train, test = data.split(test=["e", "q", "v"])
    m = delan.train(train, epochs=3, width=16, dtype="f64", seed=0, prior="hamiltonian", fit="combined")
    r = m.result
    assert r["training"]["fit"] == "combined"
    assert np.isfinite(r["forward"]["train"]["acceleration_mse"])
    with pytest.raises(ValueError, match="fit"):
        delan.train(train, epochs=1, width=8, fit="sideways")


def test_blackbox_hamiltonian_trains_forward_and_reports_its_newton_solves(data):
    # p is solved from qd = dH/dp by Newton's method; the result carries the solves' residual.
    assert "blackbox-hamiltonian" in delan.priors()
    train, _ = data.split(test=["e", "q", "v"])
    m = delan.train(train, epochs=2, width=8, dtype="f64", seed=0, prior="blackbox-hamiltonian", fit="combined")
    r = m.result
    assert np.isfinite(r["forward"]["train"]["acceleration_mse"])
    newton = r["prior_parameters"]["newton"]
    assert newton["solves"] > 0 and newton["largest_residual"] < 1e-9
    with pytest.raises(ValueError, match="newton_steps"):
        delan.train(train, epochs=1, width=8, prior="blackbox-hamiltonian", prior_config={"newton_steps": 0})


def test_non_conservative_parts_are_named(data):
    train, _ = data.split(test=["e", "q", "v"])
    m = delan.train(train, epochs=1, width=8, dtype="f64", prior="friction")
    d = m.decompose(data.q[:5], data.qd[:5], data.qdd[:5])
    assert "non_conservative" in d
    parts = [k for k in d if k not in ("torque", "inertial", "coriolis", "gravity", "non_conservative")]
    assert parts, d.keys()
    np.testing.assert_allclose(sum(d[k] for k in parts), d["non_conservative"], atol=1e-12)
    total = d["inertial"] + d["coriolis"] + d["gravity"] + d["non_conservative"]
    np.testing.assert_allclose(total, d["torque"], atol=1e-12)


def test_predictor_writes_into_out(model, data):
    p = model.predictor()
    out = np.zeros(2)
    r = p.inverse(data.q[0], data.qd[0], data.qdd[0], out=out)
    assert r is out
    np.testing.assert_allclose(out, model.inverse(data.q[0], data.qd[0], data.qdd[0]), atol=1e-12)


def test_callback_reports_and_stops(data):
    seen = []

    def cb(epoch, m):
        seen.append((epoch, m["loss"], m["validation_mse"]))
        return epoch < 4

    m = delan.train(data, epochs=50, width=8, val_count=3, eval_every=2, callback=cb, callback_every=2)
    assert [e for e, _, _ in seen] == [2, 4]
    assert m.result["epochs"] == 4
    assert all(v is not None for _, _, v in seen)
    assert [l for _, l, _ in seen] == [m.result["loss_history"][1], m.result["loss_history"][3]]


def test_callback_error_propagates(data):
    def cb(epoch, m):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        delan.train(data, epochs=5, width=8, callback=cb)


def interrupted(call):
    """Seconds from the start until `call()` raised KeyboardInterrupt, with a Ctrl-C 0.5 s in."""
    # interrupt_main does nothing while SIGINT is ignored, which it is in a process started
    # in the background by a non-interactive shell (`.ci/run &`): the test then ran on to the
    # end. Python's own handler is what a terminal user has.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, _thread.interrupt_main)
    timer.start()
    start = time.monotonic()
    try:
        with pytest.raises(KeyboardInterrupt):
            call()
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    return time.monotonic() - start


def test_ctrl_c_interrupts_training(data):
    assert interrupted(lambda: delan.train(data, epochs=1_000_000, width=8)) < 10


def test_ctrl_c_interrupts_online():
    # 50 passes of online DeLaN learning take minutes; Ctrl-C stops the run (inside the
    # control loop or between epochs) and raises at once, as in training.
    assert interrupted(lambda: delan.online(robot="two-link", model="delan", iterations=50)) < 10


@pytest.mark.parametrize("kind", ["gpr", "svr"])
def test_ctrl_c_interrupts_a_baseline_fit(data, kind):
    # gpr: an exact GP on about 1,800 samples with a long hyperparameter search, which checks
    # before each likelihood evaluation and within each factorisation; svr: the default grid
    # (18 SMO runs per joint), whose SMO runs on a thread of its own that is left to finish.
    # Either takes far longer than the test uninterrupted; Ctrl-C at 0.5 s ends the call
    # well within a second of it.
    train, _ = data.split(test=[l for l in data.labels[:8]])
    settings = {"fit": {"hyper_subset": 1500, "max_iters": 500}} if kind == "gpr" else None
    assert interrupted(lambda: delan.train(train, model=kind, model_config=settings)) < 1.5


def test_a_baseline_reports_its_steps_and_the_callback_stops_it(data):
    train, _ = data.split(test=[l for l in data.labels[:14]])
    small = {"fit": {"hyper_subset": 150, "max_iters": 15}}
    seen = []
    delan.train(train, model="gpr", model_config=small, callback=lambda e, m: seen.append((e, m)))
    # 2 joints x (hyperparameter search, factorisation); the last step always reported.
    assert seen and seen[-1][0] == 4
    assert all(m["epochs"] == 4 and m["loss"] is None for _, m in seen)
    assert [e for e, _ in seen] == sorted(set(e for e, _ in seen))
    with pytest.raises(RuntimeError, match="the callback stopped the fit"):
        delan.train(train, model="gpr", model_config={"fit": {"hyper_subset": 800, "max_iters": 200}},
                    callback=lambda e, m: False)


def test_gil_is_released_while_training(data):
    done = threading.Event()
    ticks = [0]

    def count():
        while not done.is_set():
            ticks[0] += 1

    t = threading.Thread(target=count)
    t.start()
    start = time.monotonic()
    # Long enough that the count below means something (20 epochs took 0.13 s in CI once the
    # training ran on a thread of its own).
    delan.train(data, epochs=80, width=32)
    elapsed = time.monotonic() - start
    done.set()
    t.join()
    # The counting thread ran during training, far more than the GIL's 5 ms switch
    # interval would allow it with training holding the GIL.
    assert elapsed > 0.2 and ticks[0] > 1000, (elapsed, ticks[0])


def test_options_are_the_requests_with_defaults_and_help():
    opts = delan.train_options()
    for name in ("model", "prior", "width", "epochs", "seed", "val_tail", "prior_config", "model_config", "diag_shift"):
        assert name in opts, name
    assert "data" not in opts and "out" not in opts
    assert opts["epochs"]["default"] == 10_000 and opts["dtype"]["default"] == "f32"
    assert "robot" in delan.online_options()
    assert "energy" in delan.priors() and "gpr" in delan.model_kinds()
    # Each prior's and kind's default settings, the objects prior_config= / model_config=
    # are merged over: the friction prior's learned coefficients, GPR's fit.
    friction = delan.priors()["friction"]
    assert friction["about"] and friction["settings"]["base"]["name"] == "energy"
    assert "initial_coulomb" in friction["settings"]
    assert delan.model_kinds()["gpr"]["settings"]["fit"]["max_exact"] > 0
    assert delan.model_kinds()["ffnn"]["settings"] is None
    # help(delan.train) shows every option with its default and help.
    sig = inspect.signature(delan.train)
    for name, o in opts.items():
        assert sig.parameters[name].default == o["default"], name
        assert f"{name} = {o['default']!r}: {o['help']}" in delan.train.__doc__, name
    assert inspect.signature(delan.online).parameters["iterations"].default == 5


def test_negative_and_numpy_values_reach_the_request(data):
    # A negative value is a value, not a flag (the argv of the first editions refused it).
    m = delan.train(data, diag_shift=-1.0, epochs=np.int64(5), width=8, dtype="f64")
    assert m.config["prior"]["config"]["mass"]["diag_shift"] == -1.0
    assert m.result["epochs"] == 5


def test_baseline_and_prior_config_kwargs(data):
    train, test = data.split(test=["e", "q", "v"])
    m = delan.train(train, model="ffnn", epochs=2, width=8)
    assert m.kind == "ffnn"
    with pytest.raises(ValueError, match="mass matrix"):
        m.mass_matrix(test.q)
    d = delan.train(train, epochs=1, width=8, prior_config={"mass": {"eps": 0.5}}, keep_last_batch=True)
    assert d.config["prior"]["config"]["mass"]["eps"] == 0.5


def test_zero_rows_give_zero_rows(model, data):
    # (0, n_dof) inputs are an empty batch, not a crash: every output has zero rows.
    z = np.zeros((0, 2))
    assert model.inverse(z, z, z).shape == (0, 2)
    assert model.forward(z, z, z).shape == (0, 2)
    assert model.mass_matrix(z).shape == (0, 2, 2)
    assert all(v.shape == (0,) for v in model.energy(z, z).values())
    train, _ = data.split(test=["e", "q", "v"])
    friction = delan.train(train, epochs=1, width=8, dtype="f64", prior="friction")
    d = friction.decompose(z, z, z)
    assert "friction" in d and "non_conservative" in d
    assert all(v.shape == (0, 2) for v in d.values()), {k: v.shape for k, v in d.items()}
    # A kind without a decomposition says so for zero rows as for any.
    _, one = data.split(test=["a"])
    gpr = delan.train(one, model="gpr", model_config={"fit": {"hyper_subset": 50, "max_iters": 5}})
    assert gpr.inverse(z, z, z).shape == (0, 2)
    with pytest.raises(ValueError):
        gpr.decompose(z, z, z)


def test_read_only_out_is_refused(model, tmp_path):
    p = model.predictor()
    q = np.zeros(2)
    f = tmp_path / "out.f8"
    np.zeros(2).tofile(f)
    ro = np.memmap(f, dtype="f8", mode="r", shape=(2,))
    with pytest.raises(ValueError, match="read-only"):
        p.inverse(q, q, q, out=ro)
    frozen = bytes(16)
    with pytest.raises(ValueError, match="read-only"):
        p.inverse(q, q, q, out=np.frombuffer(frozen))
    assert frozen == bytes(16)
    # A writeable one still works.
    assert p.inverse(q, q, q, out=np.zeros(2)).shape == (2,)


def test_complex_and_masked_inputs_are_refused(model, data):
    q = data.q[:3]
    with pytest.raises(ValueError, match="complex"):
        model.inverse(q + 1j, q, q)
    masked = np.ma.masked_array(q, mask=np.zeros_like(q, dtype=bool))
    with pytest.raises(ValueError, match="masked"):
        model.inverse(masked, q, q)
    p = model.predictor()
    with pytest.raises(ValueError, match="complex"):
        p.inverse(q[0] + 0j, q[0], q[0])
    # Real float64, float32 and integer arrays still pass.
    assert model.inverse(q.astype(np.float32), q, q).shape == (3, 2)


def test_version():
    assert delan.__version__ == "0.1.0"


def test_f32_model_refuses_inputs_beyond_f32_range(data):
    train, _ = data.split(test=["e", "q", "v"])
    m = delan.train(train, epochs=1, width=8, dtype="f32")
    q = data.q[:2].copy()
    q[1, 0] = 1e39
    with pytest.raises(ValueError, match="beyond the f32 model's range"):
        m.inverse(q, q * 0, q * 0)
    assert np.all(np.isfinite(m.inverse(data.q[:2], data.qd[:2], data.qdd[:2])))
