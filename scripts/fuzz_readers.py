"""Mutation fuzzing of the cloud readers: every registered format, random corruptions of valid files.

Each sample file (one per writer, written from a small real cloud, plus a CARMEN log, a ranges CSV
and a binary_compressed PCD) is corrupted at random (bit flips, truncation, inserted or repeated
bytes, header numbers replaced by huge, negative or odd values) and read with ``load_cloud`` under
a memory limit and a per-file time limit. The contract: a cloud, or a ``RegistrationError`` whose
one-line message starts with the file name. Anything else -- another exception type, an
"unexpected reader failure" (a reader bug caught by the safety net), a message of several lines,
a read slower than the limit, a warning other than numpy's floating-point ones (the CLI hides
those) -- is printed with a reproducer saved under ``--keep``.

Usage::

    python scripts/fuzz_readers.py [--cases 3000] [--seed 0] [--keep fuzz-failures/]
"""

from __future__ import annotations

import argparse
import re
import resource
import signal
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from registration import resources  # noqa: E402
from registration.io import load_cloud, save_cloud  # noqa: E402
from registration.types import Cloud, RegistrationError  # noqa: E402

TIME_LIMIT_S = 5


class Slow(Exception):
    pass


def _alarm(signum, frame):  # noqa: ARG001
    raise Slow()


def samples(folder: Path) -> list[Path]:
    """Small valid files of every writable format, and the read-only ones we have."""
    rng = np.random.default_rng(0)
    pts = load_cloud(resources.data() / "bunny-pcl" / "bun0.pcd").points[:300]
    nrm = rng.normal(size=pts.shape)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cloud = Cloud(pts, normals=nrm, attributes={"intensity": rng.uniform(0, 1, len(pts)).astype(np.float32)})
    out = []
    for name, kw in (("a.pcd", {}), ("b.pcd", {"ascii": True}), ("c.ply", {}), ("d.bin", {}), ("e.npy", {}),
                     ("f.xyz", {}), ("g.csv", {}), ("h.pts", {}), ("i.ply.gz", {}), ("j.xyz.bz2", {}),
                     ("k.pcd.xz", {})):
        save_cloud(folder / name, cloud, **kw)
        out.append(folder / name)
    try:
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.io.write_point_cloud(str(folder / "l.pcd"), pc, compressed=True)  # binary_compressed (LZF)
        out.append(folder / "l.pcd")
    except Exception:  # noqa: BLE001 - Open3D is optional for the fuzzer
        pass
    try:
        import laspy

        hdr = laspy.LasHeader(point_format=3, version="1.2")
        hdr.scales = [0.001] * 3
        las = laspy.LasData(hdr)
        las.x, las.y, las.z = pts.T
        las.intensity = np.arange(len(pts), dtype=np.uint16)
        las.write(str(folder / "m.las"))
        out.append(folder / "m.las")
    except Exception:  # noqa: BLE001 - laspy is optional
        pass
    log = Path(__file__).resolve().parents[1] / "tests" / "data" / "intel" / "intel_4970_5000.clf"
    (folder / "n.clf").write_bytes(log.read_bytes()[:20000])
    out.append(folder / "n.clf")
    ranges = ["# ranges angle_min_deg=-135 angle_increment_deg=0.25 max_range=30"]
    ranges += [",".join(f"{v:.3f}" for v in rng.uniform(0.5, 10, 1081)) for _ in range(3)]
    (folder / "o.csv").write_text("\n".join(ranges) + "\n")
    out.append(folder / "o.csv")
    return out


_NUMBER = re.compile(rb"\d+")


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One to three random corruptions of ``data``."""
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 7))
        n = len(b)
        if n == 0:
            b += bytes(rng.integers(0, 256, 16, dtype=np.uint8))
            continue
        head = min(n, 600)  # most format trouble is in the header
        if op == 0:  # bit flips, mostly in the header
            for _ in range(int(rng.integers(1, 8))):
                i = int(rng.integers(0, head if rng.random() < 0.7 else n))
                b[i] ^= 1 << int(rng.integers(0, 8))
        elif op == 1:  # truncate
            del b[int(rng.integers(0, n)):]
        elif op == 2:  # insert random bytes
            i = int(rng.integers(0, n))
            b[i:i] = bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
        elif op == 3:  # repeat a chunk
            i = int(rng.integers(0, n))
            j = min(n, i + int(rng.integers(1, 4096)))
            b[j:j] = b[i:j]
        elif op == 4:  # a header number becomes huge, negative, zero or odd
            nums = list(_NUMBER.finditer(bytes(b[:head])))
            if nums:
                m = nums[int(rng.integers(0, len(nums)))]
                new = rng.choice([b"0", b"-1", b"99999999999999999999", b"4294967297", b"1e308", b"nan", b"3.5",
                                  b"2147483648", b"65537"])
                b[m.start():m.end()] = new
        elif op == 5:  # a header line duplicated or deleted
            lines = bytes(b[:head]).split(b"\n")
            if len(lines) > 2:
                k = int(rng.integers(0, len(lines) - 1))
                lines = lines[:k] + lines[k + 1:] if rng.random() < 0.5 else lines[:k] + [lines[k]] + lines[k:]
                b[:head] = b"\n".join(lines)
        else:  # zero a block
            i = int(rng.integers(0, n))
            b[i:i + int(rng.integers(1, 256))] = bytes(min(n - i, int(rng.integers(1, 256))))
    return bytes(b)


def check(path: Path) -> str | None:
    """None when ``load_cloud(path)`` keeps the contract, else what broke it."""
    signal.alarm(TIME_LIMIT_S)
    t0 = time.perf_counter()
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            load_cloud(str(path))
    except RegistrationError as exc:
        msg = str(exc)
        if "\n" in msg:
            return f"multi-line message: {msg!r}"
        if "unexpected reader failure" in msg:
            return msg
        if not msg.startswith(str(path)):
            return f"message does not start with the file name: {msg!r}"
    except Slow:
        return f"slower than {TIME_LIMIT_S} s"
    except MemoryError:
        return "MemoryError"
    except Exception as exc:  # noqa: BLE001 - what the fuzzer looks for
        return f"{type(exc).__name__}: {exc}"
    finally:
        signal.alarm(0)
    if time.perf_counter() - t0 > TIME_LIMIT_S:
        return f"slower than {TIME_LIMIT_S} s"
    # the CLI hides numpy's floating-point RuntimeWarnings; any other warning would reach the user
    loud = [w for w in caught if not issubclass(w.category, RuntimeWarning)]
    if loud:
        return f"warning {loud[0].category.__name__}: {loud[0].message}"
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=Path("fuzz-failures"))
    args = ap.parse_args()
    resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))
    signal.signal(signal.SIGALRM, _alarm)
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        files = samples(folder)
        originals = {f: f.read_bytes() for f in files}
        for f in files:
            bad = check(f)
            assert bad is None, f"valid sample {f.name} fails: {bad}"
        failures: dict[str, tuple[Path, bytes]] = {}
        per_format = {f.name: 0 for f in files}
        t0 = time.perf_counter()
        for k in range(args.cases):
            src = files[k % len(files)]
            data = mutate(originals[src], rng)
            case = folder / f"case-{src.name}"
            case.write_bytes(data)
            bad = check(case)
            if bad is not None:
                key = f"{src.name}: {re.sub(r'[0-9]+', 'N', bad)[:160]}"
                if key not in failures:
                    failures[key] = (src, data)
                    per_format[src.name] += 1
        dt = time.perf_counter() - t0
    print(f"{args.cases} cases over {len(files)} formats in {dt:.1f} s: {len(failures)} distinct failures")
    if failures:
        args.keep.mkdir(parents=True, exist_ok=True)
        for i, (key, (src, data)) in enumerate(failures.items()):
            keep = args.keep / f"{i:03d}-{src.name}"
            keep.write_bytes(data)
            print(f"  {keep}: {key}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
