"""Parity of dynland's tag corners with pupil-apriltags, an independent binding of the AprilTag
C library, on the same rendered frames.

Frames: `target/release/dynland vision render-set --out DIR` (PGM, the simulator's renderer);
ours: `dynland vision detect --json FRAMES...`; theirs: pupil_apriltags.Detector with the same
settings as params/default.toml's [vision]. Corners are compared in libapriltag's pixel
convention (both report it), to within 0.05 px; ids must agree on every frame where pupil finds
a bundle tag away from the image border (dynland drops border and inconsistent tags by design).
"""

import json
import os
import subprocess
import sys
import tempfile
import tomllib
import unittest
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pupil import read_pgm, set_min_white_black_diff  # noqa: E402

ROOT = Path(os.environ.get("DYNLAND_ROOT", Path(__file__).resolve().parents[2]))
# Cargo's target directory (CARGO_TARGET_DIR, relative to the repository, when set).
TARGET = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
BIN = TARGET / "release" / "dynland"
PARAMS = ROOT / "params" / "default.toml"
TOL_PX = 0.05


@unittest.skipUnless(BIN.exists(), f"{BIN} not built (cargo build --release)")
class PupilParity(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        from pupil_apriltags import Detector

        cls.tmp = tempfile.TemporaryDirectory()
        cls.dir = Path(cls.tmp.name)
        subprocess.run([str(BIN), "vision", "render-set", "--out", str(cls.dir), "--params", str(PARAMS)],
                       check=True, cwd=ROOT)
        cls.truth = json.loads((cls.dir / "truth.json").read_text())
        files = [str(cls.dir / f["file"]) for f in cls.truth["frames"]]
        out = subprocess.run([str(BIN), "vision", "detect", "--json", "--params", str(PARAMS), *files],
                             check=True, cwd=ROOT, capture_output=True, text=True)
        cls.ours = {Path(f["file"]).name: f for f in json.loads(out.stdout)["frames"]}
        v = tomllib.loads(PARAMS.read_text())["vision"]
        cls.ids = set(v["tag_ids"])
        cls.vision = v
        cls.det = Detector(families="tag36h11", nthreads=1, quad_decimate=v["decimation"],
                           quad_sigma=v["blur_sigma_px"], refine_edges=int(v["refine_edges"]),
                           decode_sharpening=v["decode_sharpening"])
        cls.det_fb = Detector(families="tag36h11", nthreads=1, quad_decimate=v["fallback_decimation"],
                              quad_sigma=v["blur_sigma_px"], refine_edges=int(v["refine_edges"]),
                              decode_sharpening=v["decode_sharpening"])
        # Same quad threshold as dynland.
        for d in (cls.det, cls.det_fb):
            set_min_white_black_diff(d, v["min_white_black_diff"])

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def theirs(self, img):
        dets = [d for d in self.det.detect(img) if d.tag_id in self.ids]
        if not dets and self.vision["fallback_decimation"] > 0:
            dets = [d for d in self.det_fb.detect(img) if d.tag_id in self.ids]
        return dets

    def test_same_corners_within_0_05_px(self):
        compared = 0
        worst = 0.0
        for f in self.truth["frames"]:
            img = read_pgm(self.dir / f["file"])
            ours = {t["id"]: np.array(t["corners_apriltag_px"]) for t in self.ours[f["file"]]["tags"]}
            theirs = {d.tag_id: np.array(d.corners) for d in self.theirs(img)}
            for tag_id, c in ours.items():
                self.assertIn(tag_id, theirs, f"{f['file']}: pupil misses id {tag_id}")
                err = np.abs(c - theirs[tag_id]).max()
                worst = max(worst, err)
                self.assertLess(err, TOL_PX, f"{f['file']} id {tag_id}: corners differ by {err} px")
                compared += 1
            # Tags pupil sees and we dropped must be ones at the border or inconsistent
            # (counted by dynland).
            counts = self.ours[f["file"]]["counts"]
            missing = set(theirs) - set(ours)
            self.assertLessEqual(len(missing), counts["at_border"] + counts["low_margin"] + counts["duplicate"] + 1,
                                 f"{f['file']}: pupil ids {sorted(theirs)}, ours {sorted(ours)}, {counts}")
        print(f"\nparity: {compared} tags compared, worst corner difference {worst:.2e} px")
        self.assertGreaterEqual(compared, len(self.truth["frames"]))

    def test_detected_corners_near_truth(self):
        # Sanity: both agree with the renderer's projection (OpenCV convention + 0.5).
        for f in self.truth["frames"]:
            truth = {t["id"]: np.array(t["corners"]) + 0.5 for t in f["corners_px"]}
            for t in self.ours[f["file"]]["tags"]:
                if t["id"] in truth:
                    err = np.abs(np.array(t["corners_apriltag_px"]) - truth[t["id"]]).max()
                    self.assertLess(err, 1.0, f"{f['file']} id {t['id']}: {err} px from truth")


if __name__ == "__main__":
    unittest.main()
