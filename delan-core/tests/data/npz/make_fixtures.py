"""Writes the numpy-made .npz fixtures of delan-core's npz tests (numpy 2.x).

Run from this directory: python make_fixtures.py. Each file is small; the values follow
closed forms the Rust tests recompute, so a reader that shuffles, truncates or misreads
any element fails them.
"""
import struct
import zipfile

import numpy as np

N, NDOF = 24, 2
i = np.arange(N, dtype=np.float64)[:, None]
j = np.arange(NDOF, dtype=np.float64)[None, :]


def traj(k):
    """Trajectory k: q = sin(0.1 i + j + k), qd = cos(...), qdd = -q, tau = 2 q + qd, t = i / 100."""
    a = 0.1 * i + j + k
    return {
        "t": i[:, 0] / 100.0,
        "q": np.sin(a),
        "qd": np.cos(a),
        "qdd": -np.sin(a),
        "tau": 2.0 * np.sin(a) + np.cos(a),
    }


def layouts(k):
    """The same values stored every way numpy stores floats."""
    d = traj(k)
    return {
        f"{k}/t": d["t"],
        f"{k}/q": d["q"],  # <f8, C order
        f"{k}/qd": np.asfortranarray(d["qd"]),  # <f8, Fortran order
        f"{k}/qdd": d["qdd"].astype("<f4"),  # float32
        f"{k}/tau": d["tau"].astype(">f8"),  # big-endian
    }


members = {**layouts(0), **layouts(1)}
np.savez("numpy_savez.npz", **members)
np.savez_compressed("numpy_savez_compressed.npz", **members)
# Without qdd (estimated on load) and big-endian float32 Fortran q.
no_qdd = {k: v for k, v in layouts(0).items() if not k.endswith("qdd")}
no_qdd["0/q"] = np.asfortranarray(traj(0)["q"].astype(">f4"))
np.savez_compressed("numpy_no_qdd.npz", **no_qdd)

for name, arr in {
    "bool": np.zeros((N, NDOF), dtype=bool),
    "int64": np.zeros((N, NDOF), dtype=np.int64),
    "float16": np.zeros((N, NDOF), dtype=np.float16),
    "complex128": np.zeros((N, NDOF), dtype=np.complex128),
    "unicode": np.array([["ab"] * NDOF] * N),
    "structured": np.zeros(N, dtype=[("q", "<f8"), ("tau", "<f8")]),
}.items():
    d = layouts(0)
    d["0/tau"] = arr
    np.savez(f"dtype_{name}.npz", **d)

# A second member of the same name (zipfile warns but writes it).
import warnings

warnings.simplefilter("ignore")
with zipfile.ZipFile("duplicate.npz", "w") as z:
    for k, v in layouts(0).items():
        with z.open(k + ".npy", "w") as f:
            np.lib.format.write_array(f, np.ascontiguousarray(v))
    with z.open("0/q.npy", "w") as f:
        np.lib.format.write_array(f, np.zeros((N, NDOF)))


def npy_bytes(arr, shape_text=None):
    """An npy of arr, its header's shape replaced by shape_text if given (same length)."""
    import io

    b = io.BytesIO()
    np.lib.format.write_array(b, arr)
    raw = b.getvalue()
    if shape_text is None:
        return raw
    hlen = struct.unpack("<H", raw[8:10])[0]
    header = raw[10 : 10 + hlen].decode("latin1")
    start = header.index("'shape': ") + len("'shape': ")
    end = header.index(")", start) + 1
    header = header[:start] + shape_text + header[end:]
    header = header.rstrip(" \n").ljust(hlen - 1) + "\n"
    assert len(header) == hlen
    return raw[:10] + header.encode("latin1") + raw[10 + hlen :]


def archive(path, q_bytes, method=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression=method) as z:
        d = layouts(0)
        for k, v in d.items():
            data = q_bytes if k == "0/q" else npy_bytes(np.ascontiguousarray(v))
            z.writestr(k + ".npy", data)


q = traj(0)["q"]
# A claimed shape of 2^55 x 2 elements over 384 bytes of data, and one whose byte count
# overflows 64 bits: today's candle reader panics or aborts allocating.
archive("huge_shape.npz", npy_bytes(q, "(36028797018963968, 2)"))
archive("overflow_shape.npz", npy_bytes(q, "(1152921504606846976, 16)"))


def patch_sizes(path, member, new_size):
    """Rewrites member's uncompressed size in its local header and central directory entry."""
    raw = bytearray(open(path, "rb").read())
    name = member.encode()
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(member)
    lh = info.header_offset
    assert raw[lh : lh + 4] == b"PK\x03\x04"
    struct.pack_into("<I", raw, lh + 22, new_size)
    eocd = raw.rindex(b"PK\x05\x06")
    cd = struct.unpack("<I", raw[eocd + 16 : eocd + 20])[0]
    while True:
        assert raw[cd : cd + 4] == b"PK\x01\x02"
        nlen, elen, clen = struct.unpack("<HHH", raw[cd + 28 : cd + 34])
        if raw[cd + 46 : cd + 46 + nlen] == name:
            struct.pack_into("<I", raw, cd + 24, new_size)
            break
        cd += 46 + nlen + elen + clen
    open(path, "wb").write(raw)


# A deflated member whose shape and declared size agree on 2^24 x 2 float64 (256 MiB) while
# the stream holds 384 bytes: the declared size lies, so only the deflate bound stops it.
big = npy_bytes(q, "(16777216, 2)")
archive("lying_size.npz", big, zipfile.ZIP_DEFLATED)
hlen = struct.unpack("<H", big[8:10])[0]
patch_sizes("lying_size.npz", "0/q.npy", 10 + hlen + 16777216 * 2 * 8)
# A deflated member whose shape and declared size agree on 48 values, but whose stream was
# cut to 40 of them (size fields lie, CRC of the short data kept).
short = npy_bytes(q)[: -8 * 8]
archive("truncated.npz", short, zipfile.ZIP_DEFLATED)
patch_sizes("truncated.npz", "0/q.npy", len(short) + 64)
print("wrote fixtures")
