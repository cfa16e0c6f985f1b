"""The hostile-input table (issue 31): every entry point that takes arrays, given zero rows,
NaN, Inf, wrong dtypes, complex and masked arrays, non-contiguous, misaligned and read-only
buffers, wrong shapes, and for the predictor's ``out=`` read-only, wrong-dtype, wrong-shape,
non-contiguous and misaligned arrays. Each case states what it must do: raise a given
``Exception`` subclass (never a ``pyo3_runtime.PanicException``, a BaseException, nor a
crash), or return the documented result.

``test_hostile.py`` runs every case as a pytest parameter; run this file to print the
table (markdown) for a closing note:

    python python/tests/hostile.py
"""
import pathlib
import sys
import tempfile

import numpy as np

import delan

DATA = pathlib.Path(__file__).resolve().parents[2] / "data" / "character_data.npz"


class Fixtures:
    """The models and inputs the cases use, built once: a tiny f64 DeLaN, an FF-NN and a GPR
    on the character data, and four real samples."""

    def __init__(self):
        ds = delan.Dataset.from_npz(DATA)
        train, _ = ds.split(test=["e", "q", "v"])
        self.delan = delan.train(train, epochs=1, width=8, dtype="f64", seed=0)
        self.ffnn = delan.train(train, model="ffnn", epochs=1, width=8, dtype="f64")
        _, one = ds.split(test=["a"])
        self.gpr = delan.train(one, model="gpr", model_config={"fit": {"hyper_subset": 50, "max_iters": 5}})
        self.q, self.qd, self.qdd, self.tau = (np.array(getattr(ds, f)[:4]) for f in ("q", "qd", "qdd", "tau"))
        self.tmp = pathlib.Path(tempfile.mkdtemp(prefix="delan-hostile-"))


def raises(kind):
    """Expectation: the call raises `kind` (an Exception subclass)."""
    return ("raises", kind)


def returns(check, what):
    """Expectation: the call returns a value `check(value)` accepts, described as `what`."""
    return ("returns", check, what)


def _shape(shape):
    return lambda r: np.shape(r) == shape


# Input variants of a (4, 2) array `a` (fx.q and the like): name -> (make, expectation kind).
def _misaligned(a):
    buf = bytearray(a.nbytes + 1)
    m = np.frombuffer(buf, dtype=np.float64, offset=1, count=a.size).reshape(a.shape)
    m[...] = a
    return m


def _read_only(a):
    r = a.copy()
    r.setflags(write=False)
    return r


def _strided(a):
    wide = np.zeros((a.shape[0], 2 * a.shape[1]))
    wide[:, ::2] = a
    return wide[:, ::2]


def _with(a, value):
    b = a.copy()
    b[1, 0] = value
    return b


BAD_VALUES = [
    ("NaN", lambda a: _with(a, np.nan), raises(ValueError)),
    ("Inf", lambda a: _with(a, np.inf), raises(ValueError)),
    ("-Inf", lambda a: _with(a, -np.inf), raises(ValueError)),
    ("str dtype (numeric text)", lambda a: a.astype(str), raises(ValueError)),
    ("object dtype (None)", lambda a: np.full(a.shape, None, dtype=object), raises(ValueError)),
    ("object dtype (floats)", lambda a: a.astype(object), raises(ValueError)),
    ("datetime64", lambda a: a.astype("datetime64[s]"), raises(ValueError)),
    ("complex", lambda a: a + 0j, raises(ValueError)),
    ("masked", lambda a: np.ma.masked_array(a, mask=np.zeros(a.shape, bool)), raises(ValueError)),
    ("wrong width (4, 3)", lambda a: np.zeros((a.shape[0], 3)), raises(ValueError)),
    ("3-D (1, 4, 2)", lambda a: a[None], raises(ValueError)),
    ("scalar", lambda a: np.float64(1.0), raises(ValueError)),
    ("fewer rows (3, 2)", lambda a: a[:3], raises(ValueError)),
]
# Inputs that are converted, not refused (the documented result): (name, input made of a,
# the C-contiguous float64 array whose result it must give exactly).
_same_array = lambda a: a  # noqa: E731
SAME_VALUES = [
    ("non-contiguous (strided)", _strided, _same_array),
    ("Fortran order", np.asfortranarray, _same_array),
    ("read-only input", _read_only, _same_array),
    ("misaligned buffer", _misaligned, _same_array),
    ("float32", lambda a: a.astype(np.float32), lambda a: a.astype(np.float32).astype(np.float64)),
    ("list of lists", lambda a: a.tolist(), _same_array),
]


def _entry_cases(entry, call, zero_shape):
    """Cases of a three-input entry point `call(fx, a, b, c)`, the first input varied."""
    cases = [(entry, "zero rows (0, 2)", lambda fx: call(fx, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))),
              returns(zero_shape, "zero rows out"))]
    for name, make, expect in BAD_VALUES:
        cases.append((entry, name, (lambda make: lambda fx: call(fx, make(fx.q), fx.qd, fx.qdd))(make), expect))
    for name, make, ref in SAME_VALUES:
        cases.append((entry, name, (lambda make, ref: lambda fx: (call(fx, make(fx.q), fx.qd, fx.qdd), call(fx, ref(fx.q), fx.qd, fx.qdd)))(make, ref),
                      returns(_same, "the float64 array's result, exactly")))
    return cases


def _same(pair):
    got, want = pair
    if isinstance(want, dict):
        return got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)
    return np.array_equal(got, want)


def _zero_dict(d):
    return isinstance(d, dict) and d and all(v.shape == (0, 2) for v in d.values())


def _predictor_cases():
    e = "Predictor.inverse(out=)"

    def call(out):
        return lambda fx: fx.delan.predictor().inverse(fx.q[0], fx.qd[0], fx.qdd[0], out=out(fx))

    def memmap_ro(fx):
        f = fx.tmp / "out.f8"
        np.zeros(2).tofile(f)
        return np.memmap(f, dtype="f8", mode="r", shape=(2,))

    def misaligned(fx):
        return np.frombuffer(bytearray(17), dtype=np.float64, offset=1, count=2)

    def fresh(fx):
        return np.zeros(2)

    def writes_out(fx):
        out = np.zeros(2)
        r = fx.delan.predictor().inverse(fx.q[0], fx.qd[0], fx.qdd[0], out=out)
        return r is out and np.array_equal(out, fx.delan.predictor().inverse(fx.q[0], fx.qd[0], fx.qdd[0]))

    return [
        (e, "writeable float64 (2,)", writes_out, returns(lambda ok: ok, "out itself, written")),
        (e, "read-only memmap out", call(memmap_ro), raises(ValueError)),
        (e, "out over immutable bytes", call(lambda fx: np.frombuffer(bytes(16))), raises(ValueError)),
        (e, "out float32", call(lambda fx: np.zeros(2, np.float32)), raises(TypeError)),
        (e, "out int64", call(lambda fx: np.zeros(2, np.int64)), raises(TypeError)),
        (e, "out shape (3,)", call(lambda fx: np.zeros(3)), raises(ValueError)),
        (e, "out shape (2, 1)", call(lambda fx: np.zeros((2, 1))), raises(TypeError)),
        (e, "out non-contiguous", call(lambda fx: np.zeros(4)[::2]), raises(ValueError)),
        (e, "out misaligned", call(misaligned), raises(ValueError)),
        (e, "out a list", call(lambda fx: [0.0, 0.0]), raises(TypeError)),
        (e, "zero-length sample", lambda fx: fx.delan.predictor().inverse(np.zeros(0), np.zeros(0), np.zeros(0)), raises(ValueError)),
        (e, "NaN", lambda fx: fx.delan.predictor().inverse(np.array([np.nan, 0.0]), fx.qd[0], fx.qdd[0], out=fresh(fx)), raises(ValueError)),
        (e, "Inf", lambda fx: fx.delan.predictor().inverse(np.array([np.inf, 0.0]), fx.qd[0], fx.qdd[0], out=fresh(fx)), raises(ValueError)),
        (e, "complex", lambda fx: fx.delan.predictor().inverse(fx.q[0] + 0j, fx.qd[0], fx.qdd[0], out=fresh(fx)), raises(ValueError)),
        (e, "masked", lambda fx: fx.delan.predictor().inverse(np.ma.masked_array(fx.q[0]), fx.qd[0], fx.qdd[0]), raises(ValueError)),
        (e, "str dtype", lambda fx: fx.delan.predictor().inverse(fx.q[0].astype(str), fx.qd[0], fx.qdd[0]), raises(ValueError)),
        (e, "object dtype", lambda fx: fx.delan.predictor().inverse(fx.q[0].astype(object), fx.qd[0], fx.qdd[0]), raises(ValueError)),
        (e, "misaligned input", lambda fx: (fx.delan.predictor().inverse(_misaligned(fx.q[:1])[0], fx.qd[0], fx.qdd[0]),
                                            fx.delan.predictor().inverse(fx.q[0], fx.qd[0], fx.qdd[0])), returns(_same, "the aligned input's result")),
    ]


def _dataset_cases():
    e = "Dataset.from_arrays"

    def arrays(fx, **change):
        a = dict(q=fx.q, qd=fx.qd, tau=fx.tau, qdd=fx.qdd)
        a.update(change)
        return delan.Dataset.from_arrays(a["q"], a["qd"], a["tau"], qdd=a["qdd"])

    cases = [
        (e, "zero rows (0, 2)", lambda fx: arrays(fx, q=np.zeros((0, 2)), qd=np.zeros((0, 2)), tau=np.zeros((0, 2)), qdd=np.zeros((0, 2))),
         raises(ValueError)),
        (e, "mismatched lengths", lambda fx: arrays(fx, qd=fx.qd[:3]), raises(ValueError)),
        (e, "1-D arrays", lambda fx: arrays(fx, q=fx.q[:, 0], qd=fx.qd[:, 0], tau=fx.tau[:, 0], qdd=fx.qdd[:, 0]), raises(ValueError)),
        (e, "labels of another count", lambda fx: delan.Dataset.from_arrays(fx.q, fx.qd, fx.tau, qdd=fx.qdd, labels=["a", "b"]), raises(ValueError)),
        (e, "duplicate labels", lambda fx: delan.Dataset.from_arrays([fx.q, fx.q], [fx.qd, fx.qd], [fx.tau, fx.tau], qdd=[fx.qdd, fx.qdd], labels=["a", "a"]),
         raises(ValueError)),
        (e, "1e300 (beyond the dataset bound)", lambda fx: arrays(fx, tau=_with(fx.tau, 1e300)), raises(ValueError)),
    ]
    for name, make, expect in BAD_VALUES[:9]:
        cases.append((e, name, (lambda make: lambda fx: arrays(fx, tau=make(fx.tau)))(make), expect))
    # A list is several trajectories (documented), so a list of rows is rows of one sample.
    cases.append((e, "list of lists (read as trajectories)", lambda fx: arrays(fx, tau=fx.tau.tolist()), raises(ValueError)))
    for name, make, ref in SAME_VALUES[:-1]:
        cases.append((e, name, (lambda make, ref: lambda fx: (arrays(fx, tau=make(fx.tau)).tau, arrays(fx, tau=ref(fx.tau)).tau))(make, ref),
                      returns(_same, "the float64 array's dataset, exactly")))

    e = "Dataset.from_npz"

    def npz(fx, name, **members):
        path = fx.tmp / f"{name}.npz"
        np.savez(path, **{f"a/{k}": v for k, v in members.items()})
        return delan.Dataset.from_npz(path)

    def garbage(fx):
        path = fx.tmp / "garbage.npz"
        path.write_bytes(b"PK\x03\x04 not really a zip")
        return delan.Dataset.from_npz(path)

    cases += [
        (e, "zero rows (0, 2)", lambda fx: npz(fx, "zero", q=np.zeros((0, 2)), qd=np.zeros((0, 2)), qdd=np.zeros((0, 2)), tau=np.zeros((0, 2))),
         raises(ValueError)),
        (e, "NaN", lambda fx: npz(fx, "nan", q=_with(fx.q, np.nan), qd=fx.qd, qdd=fx.qdd, tau=fx.tau), raises(ValueError)),
        (e, "complex member", lambda fx: npz(fx, "complex", q=fx.q + 0j, qd=fx.qd, qdd=fx.qdd, tau=fx.tau), raises(OSError)),
        (e, "int64 member", lambda fx: npz(fx, "int", q=fx.q.astype(np.int64), qd=fx.qd, qdd=fx.qdd, tau=fx.tau), raises(OSError)),
        (e, "not a zip", garbage, raises(OSError)),
        (e, "missing file", lambda fx: delan.Dataset.from_npz(fx.tmp / "none.npz"), raises(FileNotFoundError)),
    ]
    e = "Dataset.from_csv"

    def csv(fx, name, text):
        path = fx.tmp / f"{name}.csv"
        path.write_text(text)
        return delan.Dataset.from_csv(str(path), "t=0,q=1:3,qd=3:5,tau=5:7")

    rows = "\n".join(f"{i / 100},{i},0,0,0,0,0" for i in range(50))
    cases += [
        (e, "empty file", lambda fx: csv(fx, "empty", ""), raises(ValueError)),
        (e, "NaN cell", lambda fx: csv(fx, "nan", rows + "\n0.5,nan,0,0,0,0,0\n"), raises(ValueError)),
        (e, "text cell", lambda fx: csv(fx, "text", rows + "\n0.5,abc,0,0,0,0,0\n"), raises(ValueError)),
        (e, "too few columns", lambda fx: csv(fx, "narrow", "0,1,2\n0.01,1,2\n"), raises(ValueError)),
    ]
    return cases


def _model_cases():
    cases = []
    cases += _entry_cases("Model.inverse (DeLaN)", lambda fx, a, b, c: fx.delan.inverse(a, b, c), _shape((0, 2)))
    cases += _entry_cases("Model.decompose (DeLaN)", lambda fx, a, b, c: fx.delan.decompose(a, b, c), _zero_dict)
    cases += _entry_cases("Model.forward (DeLaN)", lambda fx, a, b, c: fx.delan.forward(a, b, c), _shape((0, 2)))
    e = "Model.mass_matrix (DeLaN)"
    cases.append((e, "zero rows (0, 2)", lambda fx: fx.delan.mass_matrix(np.zeros((0, 2))), returns(_shape((0, 2, 2)), "(0, 2, 2)")))
    for name, make, expect in BAD_VALUES[:-1]:
        cases.append((e, name, (lambda make: lambda fx: fx.delan.mass_matrix(make(fx.q)))(make), expect))
    for name, make, ref in SAME_VALUES:
        cases.append((e, name, (lambda make, ref: lambda fx: (fx.delan.mass_matrix(make(fx.q)), fx.delan.mass_matrix(ref(fx.q))))(make, ref),
                      returns(_same, "the float64 array's result, exactly")))
    cases += [
        ("Model.inverse (GPR)", "zero rows (0, 2)", lambda fx: fx.gpr.inverse(*[np.zeros((0, 2))] * 3), returns(_shape((0, 2)), "(0, 2)")),
        ("Model.inverse (GPR)", "NaN", lambda fx: fx.gpr.inverse(_with(fx.q, np.nan), fx.qd, fx.qdd), raises(ValueError)),
        ("Model.inverse (GPR)", "complex", lambda fx: fx.gpr.inverse(fx.q + 1j, fx.qd, fx.qdd), raises(ValueError)),
        ("Model.decompose (GPR)", "any input", lambda fx: fx.gpr.decompose(fx.q, fx.qd, fx.qdd), raises(ValueError)),
        ("Model.decompose (GPR)", "zero rows (0, 2)", lambda fx: fx.gpr.decompose(*[np.zeros((0, 2))] * 3), raises(ValueError)),
        ("Model.mass_matrix (GPR)", "zero rows (0, 2)", lambda fx: fx.gpr.mass_matrix(np.zeros((0, 2))), raises(ValueError)),
        ("Model.forward (GPR)", "zero rows (0, 2)", lambda fx: fx.gpr.forward(*[np.zeros((0, 2))] * 3), raises(ValueError)),
        ("Model.decompose (FF-NN)", "any input", lambda fx: fx.ffnn.decompose(fx.q, fx.qd, fx.qdd), raises(ValueError)),
        ("Model.inverse (FF-NN)", "zero rows (0, 2)", lambda fx: fx.ffnn.inverse(*[np.zeros((0, 2))] * 3), returns(_shape((0, 2)), "(0, 2)")),
        ("Model.rollout (DeLaN)", "NaN torque", lambda fx: fx.delan.rollout(fx.q[0], fx.qd[0], _with(fx.tau, np.nan), 0.01), raises(ValueError)),
        ("Model.rollout (DeLaN)", "complex torque", lambda fx: fx.delan.rollout(fx.q[0], fx.qd[0], fx.tau + 0j, 0.01), raises(ValueError)),
        ("Model.rollout (DeLaN)", "torque (T, 3)", lambda fx: fx.delan.rollout(fx.q[0], fx.qd[0], np.zeros((4, 3)), 0.01), raises(ValueError)),
        ("Model.rollout (DeLaN)", "zero steps (0, 2)", lambda fx: fx.delan.rollout(fx.q[0], fx.qd[0], np.zeros((0, 2)), 0.01)[0],
         returns(_shape((1, 2)), "the initial state alone, (1, 2)")),
        ("Model.rollout (DeLaN)", "dt = NaN", lambda fx: fx.delan.rollout(fx.q[0], fx.qd[0], fx.tau, float("nan")), raises(ValueError)),
        ("Model.momentum (DeLaN without H(q, p))", "any input", lambda fx: fx.delan.momentum(fx.q, fx.qd), raises(ValueError)),
        ("Model.velocity (GPR)", "any input", lambda fx: fx.gpr.velocity(fx.q, fx.qd), raises(ValueError)),
        ("Model.rollout_canonical (DeLaN without H(q, p))", "any input", lambda fx: fx.delan.rollout_canonical(fx.q[0], fx.qd[0], fx.tau, 0.01), raises(ValueError)),
    ]
    r = "Robot.rnea (two-link)"
    robot = lambda: delan.sim.Robot.by_name("two-link")  # noqa: E731
    cases += [
        (r, "zero rows (0, 2)", lambda fx: robot().rnea(*[np.zeros((0, 2))] * 3), returns(_shape((0, 2)), "(0, 2)")),
        (r, "NaN", lambda fx: robot().rnea(_with(fx.q, np.nan), fx.qd, fx.qdd), raises(ValueError)),
        (r, "complex", lambda fx: robot().rnea(fx.q + 0j, fx.qd, fx.qdd), raises(ValueError)),
        (r, "masked", lambda fx: robot().rnea(np.ma.masked_array(fx.q), fx.qd, fx.qdd), raises(ValueError)),
    ]
    return cases


CASES = _model_cases() + _predictor_cases() + _dataset_cases()


def run(case, fx):
    """(passed, outcome text) of one case."""
    entry, name, call, expect = case
    try:
        value = call(fx)
    except BaseException as e:  # noqa: BLE001 -- a PanicException is a BaseException
        panic = type(e).__name__ == "PanicException" or not isinstance(e, Exception)
        first = str(e).splitlines()[0] if str(e) else ""
        text = f"{type(e).__name__}: {first[:90]}"
        ok = not panic and expect[0] == "raises" and isinstance(e, expect[1])
        return ok, text
    if expect[0] == "raises":
        return False, f"returned {type(value).__name__} (expected {expect[1].__name__})"
    ok = bool(expect[1](value))
    shown = value[0] if isinstance(value, tuple) else value
    if isinstance(shown, dict):
        text = "returns {" + ", ".join(f"{k}: {np.shape(v)}" for k, v in shown.items()) + "}"
    elif isinstance(shown, (bool, np.bool_)):
        text = f"returns ({expect[2]})"
    else:
        text = f"returns shape {np.shape(shown)}" + (f" ({expect[2]})" if ok else "")
    return ok, text


def expected(case):
    kind = case[3]
    return f"raises {kind[1].__name__}" if kind[0] == "raises" else f"returns {kind[2]}"


def main():
    fx = Fixtures()
    print("| # | entry point | input | expected | outcome | ok |")
    print("|---|---|---|---|---|---|")
    failed = 0
    for i, case in enumerate(CASES, 1):
        ok, text = run(case, fx)
        failed += not ok
        print(f"| {i} | {case[0]} | {case[1]} | {expected(case)} | {text.replace('|', '/')} | {'yes' if ok else 'NO'} |")
    print(f"\n{len(CASES)} cases, {len(CASES) - failed} as expected, {failed} not; none crashed the interpreter.")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
