"""Times pupil-apriltags (an independent binding of the AprilTag C library) on the same frames
as `dynland bench vision`'s standard set of independent views (its `full_frame_*` figures: each
view searched in full), and prints one JSON object side by side with ours.

Usage: python tests/interop/bench_pupil.py [--frames DIR] [--repeats N] [--decimation D]
Without --frames the standard set is rendered with `target/release/dynland vision render-set`.
Timed: detection alone (`detect_*`), and detection with pupil's own per-tag pose
(`detect_pose_p50_us`, estimate_tag_pose with the big tag's size).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pupil_apriltags import Detector

ROOT = Path(os.environ.get("DYNLAND_ROOT", Path(__file__).resolve().parents[2]))
# Cargo's target directory (CARGO_TARGET_DIR, relative to the repository, when set).
TARGET = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
BIN = TARGET / "release" / "dynland"


def read_pgm(path):
    """Reads a binary 8-bit PGM (P5) into a numpy array."""
    data = Path(path).read_bytes()
    fields = []
    i = 0
    while len(fields) < 4:
        while data[i : i + 1].isspace():
            i += 1
        if data[i : i + 1] == b"#":
            while data[i : i + 1] not in (b"\n", b""):
                i += 1
            continue
        j = i
        while not data[j : j + 1].isspace():
            j += 1
        fields.append(data[i:j])
        i = j
    assert fields[0] == b"P5", f"{path}: not a binary PGM"
    w, h, maxval = int(fields[1]), int(fields[2]), int(fields[3])
    assert maxval == 255
    return np.frombuffer(data[i + 1 : i + 1 + w * h], dtype=np.uint8).reshape(h, w)


def set_min_white_black_diff(det, value):
    """Sets libapriltag's qtp.min_white_black_diff (pupil exposes only the head of the C struct)."""
    import ctypes

    class Full(ctypes.Structure):
        _fields_ = [("nthreads", ctypes.c_int), ("quad_decimate", ctypes.c_float),
                    ("quad_sigma", ctypes.c_float), ("refine_edges", ctypes.c_int),
                    ("decode_sharpening", ctypes.c_double), ("debug", ctypes.c_int),
                    ("min_cluster_pixels", ctypes.c_int), ("max_nmaxima", ctypes.c_int),
                    ("critical_rad", ctypes.c_float), ("cos_critical_rad", ctypes.c_float),
                    ("max_line_fit_mse", ctypes.c_float), ("min_white_black_diff", ctypes.c_int),
                    ("deglitch", ctypes.c_int)]

    ctypes.cast(det.tag_detector_ptr, ctypes.POINTER(Full)).contents.min_white_black_diff = int(value)


def sched_times_ns():
    """This thread's (on-CPU, run-queue wait) times, ns, from /proc/thread-self/schedstat."""
    try:
        f = Path("/proc/thread-self/schedstat").read_text().split()
        return float(f[0]), float(f[1])
    except (OSError, IndexError, ValueError):
        return None


def render_set(out_dir):
    subprocess.run(
        [str(BIN), "vision", "render-set", "--out", str(out_dir), "--params", str(ROOT / "params/default.toml")],
        check=True,
        cwd=ROOT,
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=Path)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--decimation", type=float, default=2.0)
    ap.add_argument("--min-white-black-diff", type=int, default=None,
                    help="libapriltag qtp.min_white_black_diff (default: params/default.toml's)")
    ap.add_argument("--no-ours", action="store_true", help="do not run `dynland bench vision`")
    args = ap.parse_args()
    tmp = None
    frames_dir = args.frames
    if frames_dir is None:
        tmp = tempfile.TemporaryDirectory()
        frames_dir = Path(tmp.name)
        render_set(frames_dir)
    truth = json.loads((frames_dir / "truth.json").read_text())
    images = [read_pgm(frames_dir / f["file"]) for f in truth["frames"]]
    det = Detector(families="tag36h11", nthreads=1, quad_decimate=args.decimation,
                   quad_sigma=0.0, refine_edges=1, decode_sharpening=0.25)
    wbd = args.min_white_black_diff
    if wbd is None:
        import tomllib

        wbd = tomllib.loads((ROOT / "params" / "default.toml").read_text())["vision"]["min_white_black_diff"]
    set_min_white_black_diff(det, wbd)
    fx, fy, cx, cy = 460.0, 460.0, 319.5, 239.5
    sizes = {0: 0.14, 1: 0.05}
    times = []
    detected = 0
    sched0 = sched_times_ns()
    for rep in range(max(1, args.repeats)):
        for img in images:
            t0 = time.perf_counter()
            dets = det.detect(img)
            times.append((time.perf_counter() - t0) * 1e6)
            if rep == 0 and any(d.tag_id in sizes for d in dets):
                detected += 1
    sched1 = sched_times_ns()
    # pupil's pose API: detect(..., estimate_tag_pose=True) per call; time it separately too.
    times_pose = []
    for img in images:
        t0 = time.perf_counter()
        det.detect(img, estimate_tag_pose=True, camera_params=(fx, fy, cx + 0.5, cy + 0.5), tag_size=0.14)
        times_pose.append((time.perf_counter() - t0) * 1e6)
    times.sort()
    times_pose.sort()
    pupil = {
        "frames": len(images),
        "detected": detected,
        "repeats": max(1, args.repeats),
        "detect_p50_us": times[len(times) // 2],
        "detect_p99_us": times[min(len(times) - 1, round(0.99 * (len(times) - 1)))],
        "detect_pose_p50_us": times_pose[len(times_pose) // 2],
        "detect_cpu_mean_us": (sched1[0] - sched0[0]) * 1e-3 / len(times) if sched0 and sched1 else None,
        "run_queue_wait_mean_us": (sched1[1] - sched0[1]) * 1e-3 / len(times) if sched0 and sched1 else None,
        "decimation": args.decimation,
        "min_white_black_diff": wbd,
        "threads": 1,
    }
    out = {"pupil_apriltags": pupil}
    if not args.no_ours and BIN.exists():
        r = subprocess.run([str(BIN), "bench", "vision", "--json", "--repeats", str(args.repeats)],
                           check=True, cwd=ROOT, capture_output=True, text=True)
        out["dynland"] = json.loads(r.stdout)
    print(json.dumps(out))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
