#!/usr/bin/env python3
"""Writes the hostile-input corpus (tests/hostile/*/): the attack of issue 32 replayed as
small files, one expected error each (cases.toml says which command reads a file and what
it must answer). Standard library only; run from anywhere: `python3 tests/hostile/make.py`.
The files are committed; this script says how each was made, so a reader can check it."""
import io, os, struct, zipfile, zlib

HERE = os.path.dirname(os.path.abspath(__file__))


def out(rel, data):
    p = os.path.join(HERE, rel)
    os.makedirs(os.path.dirname(p), exist_ok=True)
    with open(p, "wb") as f:
        f.write(data if isinstance(data, bytes) else data.encode())


# ---- npz ----
def npy(shape, values, descr="<f8"):
    """An .npy file: header for `shape` and `descr`, then `values` packed as f8 (or raw bytes)."""
    d = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, repr(tuple(shape)))
    h = d.encode("latin1")
    pad = (64 - (10 + len(h) + 1) % 64) % 64
    h = h + b" " * pad + b"\n"
    body = values if isinstance(values, bytes) else struct.pack("<%dd" % len(values), *values)
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(h)) + h + body


def npz(rel, members, compress=False):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        for name, data in members:
            # A fixed time stamp, so the script remakes the committed files byte for byte.
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
            z.writestr(info, data)
    out(rel, buf.getvalue())


N = 50  # samples of a trajectory


def traj(label="a", n=N, dof=2, q=None, fields=("q", "qd", "qdd", "tau"), descr="<f8"):
    base = [0.01 * i for i in range(n * dof)]
    ms = []
    for f in fields:
        v = q if (q is not None and f == "q") else base
        ms.append(("%s/%s.npy" % (label, f), npy((n, dof), v, descr) if descr == "<f8" else npy((n, dof), bytes(16 * n * dof), descr)))
    return ms


out("npz/not-a-zip.npz", b"this is not a zip archive\n" * 4)
npz("npz/misspelt-member.npz", traj(fields=("q", "qd", "qdd_", "tau")))
npz("npz/complex-member.npz", traj(descr="<c16"))
npz("npz/nan-value.npz", traj(q=[float("nan")] + [0.0] * (2 * N - 1)))
npz("npz/infinite-value.npz", traj(q=[0.0, float("inf")] + [0.0] * (2 * N - 2)))
npz("npz/value-past-1e60.npz", traj(q=[1e61] + [0.0] * (2 * N - 1)))
npz("npz/zero-rows.npz", [(n, npy((0, 2), [])) for n in ("a/q.npy", "a/qd.npy", "a/qdd.npy", "a/tau.npy")])
npz("npz/one-joint.npz", traj(dof=1))
npz("npz/lengths-differ.npz", traj()[:3] + [("a/tau.npy", npy((N - 1, 2), [0.0] * (2 * (N - 1))))])
# A header that claims 2^40 x 2 values over a few bytes of data: refused by the archive's
# value bound before anything is inflated or allocated.
npz("npz/shape-past-the-bound.npz", [(f, npy((1 << 40, 2), b"\0" * 64)) for f in ("a/q.npy", "a/qd.npy", "a/qdd.npy", "a/tau.npy")])


def lying_deflate(rel):
    """A deflated member whose directory entry claims 2,000x its compressed size: more than
    deflate can expand, so the reader refuses it before inflating."""
    data = npy((N, 2), [0.0] * (2 * N))
    co = zlib.compressobj(9, zlib.DEFLATED, -15)
    comp = co.compress(data) + co.flush()
    crc = zlib.crc32(data) & 0xFFFFFFFF
    claimed = len(comp) * 2000
    name = b"a/q.npy"
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0, crc, len(comp), claimed, len(name), 0) + name + comp
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, 8, 0, 0, crc, len(comp), claimed, len(name), 0, 0, 0, 0, 0, 0) + name
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(central), len(local), 0)
    out(rel, local + central + end)


lying_deflate("npz/deflate-ratio-lie.npz")

# Time stamps with a gap (sample 20 is 0.1 s late): eval --rollout needs a uniform step.
stamps = [0.01 * i + (0.1 if i >= 20 else 0.0) for i in range(N)]
npz("npz/uneven-stamps.npz", [("a/t.npy", npy((N,), stamps))] + traj())

# ---- csv (delan import) ----
rows = ["%g,%g,%g,%g" % (0.01 * i, 0.02 * i, 0.1, 0.2) for i in range(200)]
out("csv/empty.csv", "")
out("csv/nan-cell.csv", "\n".join(rows[:50] + ["nan,0,0,0"] + rows[50:]) + "\n")
out("csv/text-cell.csv", "\n".join(rows[:50] + ["abc,0,0,0"] + rows[50:]) + "\n")
out("csv/too-few-columns.csv", "\n".join(r.rsplit(",", 2)[0] for r in rows) + "\n")
out("csv/ragged-row.csv", "\n".join(rows[:20] + ["1,2,3"] + rows[20:]) + "\n")
out("csv/not-utf8.csv", b"0.1,0.2,0.3,0.4\n\xff\xfe,0,0,0\n")
out("csv/time-goes-back.csv", "\n".join("%g,%s" % (0.002 * (i if i != 100 else 10), r) for i, r in enumerate(rows)) + "\n")

# ---- urdf (delan dynamics) ----
LINK = '<link name="%s"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>'


def arm(axis="1 0 0", limit='lower="-3" upper="3"', extra=""):
    return ('<?xml version="1.0"?>\n<robot name="arm"><link name="base"/>' + LINK % "l1" + LINK % "l2" +
            '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="%s"/><limit %s effort="10" velocity="10"/></joint>' % (axis, limit) +
            '<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 1 0"/><axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="10" velocity="10"/>%s</joint>' % extra +
            "</robot>\n")


out("urdf/not-xml.urdf", "robot: arm\njoints: [j1, j2]\n")
out("urdf/nested-too-deep.urdf", '<?xml version="1.0"?>\n<robot name="deep">' + "<a>" * 200 + "</a>" * 200 + "</robot>\n")
out("urdf/joints-past-the-bound.urdf", '<?xml version="1.0"?>\n<robot name="chain"><link name="l0"/>' +
    "".join('<link name="l%d"/><joint name="j%d" type="fixed"><parent link="l%d"/><child link="l%d"/></joint>' % (i, i, i - 1, i) for i in range(1, 1002)) + "</robot>\n")
out("urdf/zero-axis.urdf", arm(axis="0 0 0"))
out("urdf/inverted-limits.urdf", arm(limit='lower="1" upper="-1"'))
out("urdf/nan-limit.urdf", arm(limit='lower="nan" upper="3"'))
out("urdf/mimic-joint.urdf", arm(extra='<mimic joint="j1" multiplier="1"/>'))
# A link that points at itself: refused as an input loop, not read as "output".
loop = os.path.join(HERE, "urdf", "link-loop.urdf")
if os.path.lexists(loop):
    os.remove(loop)
os.symlink("link-loop.urdf", loop)
out("urdf/cycle.urdf", arm().replace('<parent link="base"/><child link="l1"/>', '<parent link="l2"/><child link="l1"/>'))

# ---- json ----
out("json/dynamics-overflow.json", '{"cases":[{"q":[1e308,1e308],"v":[1e308,1e308],"a":[0,0],"tau_in":[0,0]}]}\n')
out("json/dynamics-wrong-length.json", '{"cases":[{"q":[0.1],"v":[0,0],"a":[0,0],"tau_in":[0,0]}]}\n')
out("json/prior-width-past-the-bound.json", '{"width": 18446744073709551615}\n')
out("json/gpr-window-past-the-bound.json", '{"online_window": 18446744073709551615}\n')
out("json/lwpr-fields-past-the-bound.json", '{"fit": {"max_fields": 1000000000}}\n')
out("json/robot-profile-misspelt.json", '{"gains": {"kp": [200, 100], "kd": [20, 10]}, "learner": {"widht": 8}}\n')
out("json/prior-config-not-an-object.json", "[1, 2, 3]\n")

# ---- toml (reproduce --profile): the test profile with one field made hostile ----
test_profile = open(os.path.join(HERE, "..", "..", "delan-bench", "profiles", "test.toml")).read()


def profile(rel, old, new):
    assert old in test_profile, old
    out(rel, test_profile.replace(old, new, 1))


profile("toml/seeds-past-the-bound.toml", "\nseeds = 1\n", "\nseeds = 18446744073709551615\n")
profile("toml/steps-past-the-bound.toml", "\noffline_steps = 30\n", "\noffline_steps = 1000000000000000\n")
profile("toml/unknown-field.toml", "\nseeds = 1\n", "\nseeds = 1\nseedz = 2\n")
out("toml/not-toml.toml", "name = \"x\nseeds = [\n")

# ---- mcap ----
out("mcap/not-mcap.mcap", b"\x89MCAP0\r\n" + b"\x00" * 40)
out("mcap/garbage.mcap", b"GARBAGE" * 20)
