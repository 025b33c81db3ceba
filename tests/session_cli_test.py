"""The session's sky loop through the CLI: a simulated time-lapse recorded in the capture format
(`skyshade sky record`), a basis baked for a box on a ground plane, and `skyshade replay`, with a
repeated sky (recombination skipped) and a damaged frame (the bracket held, the session going on).

usage: session_cli_test.py SKYSHADE ROOT
"""
import json
import os
import subprocess
import sys
import tempfile
import unittest

SKYSHADE = ROOT = None


def run(*args):
    return subprocess.run([SKYSHADE, *args], capture_output=True, text=True, timeout=600)


class Replay(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        t = cls.tmp.name
        cls.model = os.path.join(ROOT, "fixtures", "camera-models", "allsky768-stereographic.cameramodel")
        cls.rec = os.path.join(t, "rec")
        # Asuka, Nara, on the solstice: 5 brackets 10 minutes apart; every second one repeats the
        # previous sky (new noise) so that the loop can skip it; the last is overcast.
        cls.record = run("sky", "record", "--model", cls.model, "--lat", "34.47", "--lon", "135.81",
                         "--time", "2026-06-21T10:00:00+09:00", "--interval-s", "600", "--brackets", "5",
                         "--repeat-every", "2", "--cie-types", "12,12,12,12,1", "--dome", "geodesic:4",
                         "--out", cls.rec)
        with open(os.path.join(t, "box.obj"), "w") as f:
            f.write("v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nv -1 -1 3\nv 1 -1 3\nv 1 1 3\nv -1 1 3\n"
                    "f 1 2 3 4\nf 5 8 7 6\nf 1 5 6 2\nf 2 6 7 3\nf 3 7 8 4\nf 4 8 5 1\n")
        with open(os.path.join(t, "scene.json"), "w") as f:
            json.dump({"format": "skyshade-scene", "format_version": 1, "model": "box.obj",
                       "planes": [{"name": "ground", "origin_enu": [-6, -6, 0], "u_axis": [1, 0, 0],
                                   "v_axis": [0, 1, 0], "size_m": [12, 12], "texel_m": 0.25}]}, f)
        cls.basis = os.path.join(t, "box.basis")
        cls.bake = run("bake", "--scene", os.path.join(t, "scene.json"), "--dome", "geodesic:4", "--out",
                       cls.basis, "--samples", "4", "--quiet")

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def setUp(self):
        self.assertEqual(self.record.returncode, 0, self.record.stderr)
        self.assertEqual(self.bake.returncode, 0, self.bake.stderr)

    def replay(self, rec, out, *extra):
        # Brackets 10 minutes apart: hold a sky for an hour before calling it stale.
        return run("replay", rec, "--sky-model", self.model, "--basis", self.basis, "--out", out, "--json", "--quiet",
                   "--max-sky-age-s", "3600", *extra)

    def test_clean_replay_skips_the_repeated_skies(self):
        out = os.path.join(self.tmp.name, "clean")
        r = self.replay(self.rec, out)
        self.assertEqual(r.returncode, 0, r.stderr)
        s = json.loads(r.stdout.strip().splitlines()[-1])
        self.assertEqual(s["brackets"], 5)
        self.assertEqual(s["measured"], 3, s)
        self.assertEqual(s["unchanged"], 2, "the repeated skies skip recombination")
        self.assertEqual(s["held"] + s["stale"] + s["none"] + s["refused"], 0)
        self.assertLess(s["worst_S_rms"], 0.02, "S_i against the recording's exact truth")
        for name in ("frames.jsonl", "report.md", "timing.svg", "sky.svg", "ground.exr"):
            self.assertTrue(os.path.exists(os.path.join(out, name)), name)
        with open(os.path.join(out, "frames.jsonl")) as f:
            lines = [json.loads(line) for line in f]
        self.assertEqual([l["state"] for l in lines], ["measured", "unchanged", "measured", "unchanged", "measured"])
        for l in lines[:4]:  # clear sky: the sun found where SPA puts it
            self.assertTrue(l["errors_vs_truth"]["sun_found"])
            self.assertLess(l["errors_vs_truth"]["sun_direction_deg"], 0.3)
        self.assertFalse(lines[4]["sun"]["visible"], "overcast: no sun")
        # The same recording gives the same result.
        again = self.replay(self.rec, os.path.join(self.tmp.name, "again"))
        self.assertEqual(json.loads(again.stdout.strip().splitlines()[-1])["worst_S_rms"], s["worst_S_rms"])

    def test_a_damaged_frame_holds_its_bracket(self):
        damaged = os.path.join(self.tmp.name, "damaged")
        subprocess.run(["cp", "-r", self.rec, damaged], check=True)
        frames = sorted(os.listdir(os.path.join(damaged, "cam0", "data")), key=lambda n: int(n.split(".")[0]))
        victim = os.path.join(damaged, "cam0", "data", frames[12])  # bracket 2, exposure 2
        with open(victim, "r+b") as f:
            f.seek(200)
            f.write(b"\xff" * 64)
        out = os.path.join(self.tmp.name, "damaged-out")
        r = self.replay(damaged, out)
        self.assertEqual(r.returncode, 0, r.stderr)
        s = json.loads(r.stdout.strip().splitlines()[-1])
        self.assertEqual(s["frames_damaged"], 1)
        self.assertEqual(s["held"], 1, s)
        with open(os.path.join(out, "frames.jsonl")) as f:
            lines = [json.loads(line) for line in f]
        self.assertEqual(lines[2]["state"], "held")
        self.assertIn("corrupt", lines[2]["note"])
        self.assertEqual(lines[3]["state"], "measured", "the next good bracket is measured again")
        with open(os.path.join(out, "report.md")) as f:
            self.assertIn("held", f.read())

    def test_refusals(self):
        out = os.path.join(self.tmp.name, "refused")
        r = run("replay", self.rec, "--basis", self.basis, "--out", out)
        self.assertEqual(r.returncode, 2, "no sky model")
        r = run("replay", os.path.join(self.tmp.name, "nothing-here"), "--sky-model", self.model, "--basis",
                self.basis, "--out", out)
        self.assertEqual(r.returncode, 1, r.stderr)
        r = run("sky", "record", "--model", self.model, "--lat", "34.47", "--lon", "135.81", "--time",
                "2026-06-21T23:00:00+09:00", "--brackets", "1", "--out", os.path.join(self.tmp.name, "night"))
        self.assertEqual(r.returncode, 1, "night: the sun is below the horizon")
        self.assertIn("below the horizon", r.stderr)


class LongSessionOptions(unittest.TestCase):
    """`session simulate`'s options for long sessions (bench_long_session): a steady HMD frame
    rate, views rendered every N-th frame, the sun's clock sped up, the tags looked away from."""

    def simulate(self, out, *extra):
        return run("session", "simulate", "--model", os.path.join(ROOT, "fixtures", "camera-models",
                                                                    "allsky768-stereographic.cameramodel"),
                   "--hmd-model", os.path.join(ROOT, "fixtures", "camera-models", "hmd1280-opencv8.cameramodel"),
                   "--lat", "34.47", "--lon", "135.81", "--time", "2026-06-21T09:00:00+09:00", "--brackets", "2",
                   "--interval-s", "1", "--dome", "geodesic:4", "--no-noise", "--hmd-supersample", "1",
                   "--out", out, *extra)

    def test_rate_repeats_sun_clock_and_looking_away(self):
        with tempfile.TemporaryDirectory() as t:
            out = os.path.join(t, "s")
            p = self.simulate(out, "--hmd-frames", "6", "--hmd-fps", "6", "--hmd-render-every", "2",
                              "--sun-time-scale", "600", "--tags-lost-every", "1", "--tags-lost-for", "0.4")
            self.assertEqual(p.returncode, 0, p.stderr)
            sky = [json.loads(l) for l in open(os.path.join(out, "recording", "truth.jsonl"))]
            hmd = [json.loads(l) for l in open(os.path.join(out, "recording", "hmd_truth.jsonl"))]
            self.assertEqual(len(hmd), 12)
            # 6 frames a second from each bracket's start, the brackets 1 s apart on the recording's clock.
            t0 = sky[0]["wall_ns"]
            for i, l in enumerate(hmd):
                self.assertEqual(l["wall_ns"] - t0, round(i * 1e9 / 6))
            self.assertEqual(sky[1]["wall_ns"] - t0, 1000000000)
            # The sun's clock at 600x: 10 minutes of sun between the brackets (~1.5-2.5 deg of arc).
            e0, e1 = sky[0]["sun"]["elevation_deg"], sky[1]["sun"]["elevation_deg"]
            a0, a1 = sky[0]["sun"]["azimuth_deg"], sky[1]["sun"]["azimuth_deg"]
            moved = ((e1 - e0) ** 2 + (a1 - a0) ** 2) ** 0.5
            self.assertGreater(moved, 1.0)
            self.assertLess(moved, 4.0)
            # Every second frame repeats the view before it: the same pose, the same JPEG bytes.
            jpgs = sorted(os.listdir(os.path.join(out, "recording", "cam1", "data")))
            self.assertEqual(len(jpgs), 12)
            data = [open(os.path.join(out, "recording", "cam1", "data", j), "rb").read() for j in jpgs]
            for i in range(0, 12, 2):
                self.assertEqual(hmd[i]["T_enu_hmd"], hmd[i + 1]["T_enu_hmd"])
                self.assertEqual(data[i], data[i + 1])
            self.assertNotEqual(hmd[2]["T_enu_hmd"], hmd[4]["T_enu_hmd"])
            # Looking away in the last 0.4 s of each second (frames at 4/6 and 5/6 s): the camera's
            # z axis (T_enu_hmd's third column) points south, away from the tags north of the walk.
            for i, l in enumerate(hmd):
                T = l["T_enu_hmd"]
                z_north = T[6]  # row 1 (north), column 2 (camera z)
                if (i % 6) in (4, 5):
                    self.assertLess(z_north, -0.9)
                    self.assertFalse(l["tags_in_view"])
                else:
                    self.assertGreater(z_north, 0.5)
                    self.assertNotIn("tags_in_view", l)

    def test_refusals(self):
        with tempfile.TemporaryDirectory() as t:
            p = self.simulate(os.path.join(t, "a"), "--hmd-frames", "20", "--hmd-fps", "6")
            self.assertEqual(p.returncode, 2)
            self.assertIn("--hmd-frames 20", p.stderr)
            p = self.simulate(os.path.join(t, "c"), "--sun-time-scale", "0")
            self.assertEqual(p.returncode, 2)
            self.assertIn("--sun-time-scale", p.stderr)


if __name__ == "__main__":
    SKYSHADE, ROOT = sys.argv[1], sys.argv[2]
    unittest.main(argv=[sys.argv[0], "-v"])
