"""The whole session loop on the committed demo recording (fixtures/demo-session): the sky
camera's brackets -> S_i and the sun -> recombination; the HMD camera's MJPEG frames -> pose from
the surveyed tags -> shading -> composite. Checks what the README's main command promises: every
HMD frame accounted for, composited frames written, the pose within a few cm of the simulator's
truth, a frame without enough tags passed through and said, the output identical across runs; and
the faults: a corrupt HMD frame, a recording cut short mid-line.

usage: session_demo_test.py SKYSHADE ROOT [DEMO_BASIS]
"""
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

SKYSHADE = ROOT = BASIS = None


def run(*args):
    return subprocess.run([SKYSHADE, *args], capture_output=True, text=True, timeout=900)


def last_json(p):
    return json.loads(p.stdout.strip().splitlines()[-1])


def read_text(path):
    with open(path) as f:
        return f.read()


def read_jsonl(path):
    return [json.loads(l) for l in read_text(path).splitlines() if l]


def digest(d):
    h = hashlib.sha256()
    for name in sorted(os.listdir(d)):
        with open(os.path.join(d, name), "rb") as f:
            h.update(name.encode() + f.read())
    return h.hexdigest()


class DemoSession(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.session = os.path.join(cls.tmp.name, "session")
        shutil.copytree(os.path.join(ROOT, "fixtures", "demo-session"), cls.session)
        if BASIS and os.path.exists(BASIS):
            cls.basis = BASIS  # CTest's fixture demo_basis_bake: the same bake, done once for the suite
            return
        cls.basis = os.path.join(cls.tmp.name, "pagoda.basis")
        b = run("bake", "--scene", os.path.join(cls.session, "scene.json"), "--dome", "geodesic:8", "--samples", "4",
                "--out", cls.basis)
        assert b.returncode == 0, b.stderr

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def replay(self, recording, out, *extra):
        s = self.session
        return run("replay", recording, "--site", os.path.join(s, "site.json"), "--scene", os.path.join(s, "scene.json"),
                   "--basis", self.basis, "--max-sky-age-s", "3600", "--quiet", "--json", "--out", out, *extra)

    def test_replay_composites_every_frame_it_can_and_says_why_not(self):
        out = os.path.join(self.tmp.name, "out1")
        p = self.replay(os.path.join(self.session, "recording"), out)
        self.assertEqual(p.returncode, 0, p.stderr)
        j = last_json(p)
        h = j["hmd"]
        self.assertEqual(h["frames"], 21)
        self.assertEqual(h["composited"] + h["pose_lost"] + h["no_sky"] + h["refused"], 21)
        self.assertGreaterEqual(h["composited"], 19)
        self.assertEqual(h["no_sky"], 0)
        self.assertEqual(h["refused"], 0)
        # The simulator's truth: the pose from 0.6 m tags 6 m away, corners at ~0.3 px.
        self.assertLess(h["worst_pose_error"]["position_m"], 0.05)
        self.assertLess(h["worst_pose_error"]["rotation_deg"], 0.4)
        # The sky half: 7 brackets, two repeats skipped, S_i against the truth.
        self.assertEqual(j["brackets"], 7)
        self.assertEqual(j["unchanged"], 2)
        self.assertLess(j["worst_S_rms"], 0.01)
        lines = read_jsonl(os.path.join(out, "hmd.jsonl"))
        self.assertEqual(len(lines), 21)
        for l in lines:
            self.assertIn(l["state"], ("composited", "pose_lost"))
            self.assertTrue(os.path.exists(os.path.join(out, l["out"])), l)
            if l["state"] == "pose_lost":  # said why, and the frame passes through
                self.assertTrue(l["pose"]["message"])
        # The shadow is in the composite: some frame darkens the planes where the pagoda's shadow falls.
        self.assertTrue(any(l.get("planes_in_view") == [True, True] for l in lines))
        for f in ("report.md", "hmd_timing.svg", "hmd_pose.svg", "sky.svg", "timing.svg", "ground.exr", "wall.exr"):
            self.assertTrue(os.path.exists(os.path.join(out, f)), f)
        report = read_text(os.path.join(out, "report.md"))
        self.assertIn("## HMD frames", report)
        # Deterministic: a second run writes the same frames, byte for byte.
        out2 = os.path.join(self.tmp.name, "out2")
        p2 = self.replay(os.path.join(self.session, "recording"), out2)
        self.assertEqual(p2.returncode, 0, p2.stderr)
        self.assertEqual(digest(os.path.join(out, "frames")), digest(os.path.join(out2, "frames")))

    def test_a_corrupt_hmd_frame_is_refused_and_a_cut_recording_replays_up_to_the_cut(self):
        rec = os.path.join(self.tmp.name, "damaged")
        shutil.copytree(os.path.join(self.session, "recording"), rec)
        data = os.path.join(rec, "cam1", "data")
        frames = sorted(os.listdir(data))
        with open(os.path.join(data, frames[4]), "r+b") as f:  # bytes changed: its checksum fails
            f.seek(2000)
            f.write(b"\x00" * 500)
        index = os.path.join(rec, "cam1", "data.csv")
        text = read_text(index)
        cut = text.rstrip("\n").rfind("\n", 0, len(text) - 200)  # the last lines torn off mid-line
        with open(index, "w") as f:
            f.write(text[: cut + 40])
        c = run("recording", "check", rec, "--json")
        self.assertNotEqual(c.returncode, 0)
        self.assertGreaterEqual(last_json(c)["damaged"], 1)
        out = os.path.join(self.tmp.name, "out-damaged")
        p = self.replay(rec, out)
        self.assertEqual(p.returncode, 0, p.stderr)
        h = last_json(p)["hmd"]
        self.assertLess(h["frames"], 21)          # cut short
        self.assertGreaterEqual(h["frames"], 18)  # up to its last complete line
        self.assertEqual(h["refused"], 1)         # the corrupt frame, counted, never composited
        self.assertGreaterEqual(h["composited"], h["frames"] - 3)
        lines = read_jsonl(os.path.join(out, "hmd.jsonl"))
        refused = [l for l in lines if l["state"] == "refused"]
        self.assertEqual(len(refused), 1)
        self.assertTrue(refused[0]["note"])

    def test_live_runs_the_same_loop_from_two_capture_threads(self):
        # Both cameras from the recording (its role=sky and role=hmd streams), paced in real
        # time 300x faster: the capture threads, the queue and its drop policy run as on site.
        # A live frame never waits for the sky; at 300x the whole recording (6 s) is not much
        # longer than the sky table's build, so the first posed frame may wait for the first sky
        # (--first-sky-wait-s, once) for this run to composite something on every machine.
        out = os.path.join(self.tmp.name, "live")
        s = self.session
        p = run("live", "--sky", "replay:" + os.path.join(s, "recording"), "--hmd", "replay:" + os.path.join(s, "recording"),
                "--site", os.path.join(s, "site.json"), "--scene", os.path.join(s, "scene.json"), "--basis", self.basis,
                "--radiometry", os.path.join(s, "recording", "radiometry.json"), "--replay-speed", "300",
                "--first-sky-wait-s", "120", "--max-sky-age-s", "3600", "--quiet", "--json", "--out", out)
        self.assertEqual(p.returncode, 0, p.stderr)
        j = last_json(p)
        self.assertEqual(j["brackets"], 7)
        h = j["hmd"]
        # Every HMD frame is either processed or counted as dropped (processing fell behind), and
        # every processed one composited or passed through for a reason that is counted.
        self.assertEqual(h["frames"] + j["frames_dropped"], 21)
        self.assertEqual(h["composited"] + h["pose_lost"] + h["no_sky"] + h["refused"], h["frames"])
        self.assertGreaterEqual(h["composited"], 1)  # how many depends on the machine (drops are counted)
        waited = [l for l in read_jsonl(os.path.join(out, "hmd.jsonl")) if l.get("ms", {}).get("sky_wait", 0) > 0]
        self.assertLessEqual(len(waited), 1)  # the one bounded wait for the first sky, at most
        # The wearer's latency over every frame shown (composited or passed through), in the
        # JSON and the report, with the frames over 33 and 50 ms.
        ls = h["latency_shown"]
        self.assertEqual(ls["frames"], h["frames"] - h["refused"])
        self.assertLessEqual(ls["p50"], ls["p95"])
        self.assertLessEqual(ls["p99"], ls["max"])
        self.assertLessEqual(ls["over_50_ms"], ls["over_33_ms"])
        with open(os.path.join(out, "report.md")) as f:
            self.assertIn("Latency, capture to shown, over every frame shown", f.read())
        self.assertTrue(os.path.exists(os.path.join(out, "report.md")))
        # A replayed HMD frame's latency counts from when its pacing released it.
        for l in read_jsonl(os.path.join(out, "hmd.jsonl")):
            self.assertGreaterEqual(l["latency_ms"], 0)
            self.assertLess(l["latency_ms"], 60000)
        # The HMD through the real V4L2 capture loop (the in-memory UVC device, YUYV at the lens
        # model's 1280 x 720, as fast as it can): no tags in its test pattern, so every frame is
        # passed through with the pose lost; the loop keeps the newest frame and counts the rest.
        out2 = os.path.join(self.tmp.name, "live-v4l2")
        p = run("live", "--sky", "replay:" + os.path.join(s, "recording"), "--hmd", "v4l2-fake:", "--hmd-format", "YUYV",
                "--site", os.path.join(s, "site.json"), "--scene", os.path.join(s, "scene.json"), "--basis", self.basis,
                "--radiometry", os.path.join(s, "recording", "radiometry.json"), "--replay-speed", "300",
                "--max-sky-age-s", "3600", "--duration", "3", "--quiet", "--json", "--out", out2)
        self.assertEqual(p.returncode, 0, p.stderr)
        h = last_json(p)["hmd"]
        self.assertGreaterEqual(h["frames"], 2)
        self.assertEqual(h["pose_lost"], h["frames"])
        self.assertGreater(last_json(p)["frames_dropped"], 0)
        lines = read_jsonl(os.path.join(out2, "hmd.jsonl"))
        # Searched, or (lost) left unsearched until the next search, every third frame.
        searched = [l for l in lines if l["pose"]["message"] == "no tag in view"]
        self.assertGreaterEqual(len(searched), len(lines) // 3)
        for l in lines:
            if l["pose"]["message"] != "no tag in view":
                self.assertIn("the full frame is searched every 3 frames while lost", l["pose"]["message"])
            # Capture to composite on this machine's clock: after the capture, within the 3 s run.
            self.assertGreaterEqual(l["latency_ms"], 0)
            self.assertLess(l["latency_ms"], 3000 + 60000)
        # Without the radiometry a live session cannot start: said, exit 2.
        p = run("live", "--sky", "replay:" + os.path.join(s, "recording"), "--sky-model", os.path.join(s, "sky.cameramodel"),
                "--basis", self.basis, "--out", out, "--duration", "1")
        self.assertEqual(p.returncode, 2, p.stderr)
        self.assertIn("--radiometry", p.stderr)

    def test_live_with_a_sky_camera_that_never_gives_a_sky_fails_with_the_reason(self):
        # A sky camera whose frames do not fit the sky model (the in-memory UVC device's 32 x 16
        # against the model's 768 x 768 raw RGGB), as fast as it can: every bracket is refused.
        # The session ends with exit 1 and the reason, and its report and dome plot are written
        # (it crashed writing the plot before 2026-12-14), with the notes capped. The camera's
        # sensor lags 2 frames and --settle-frames auto measures it before the first bracket.
        out = os.path.join(self.tmp.name, "live-no-sky")
        s = self.session
        p = run("live", "--sky", "v4l2-fake:32x16:lag=2", "--exposures-us", "1000,4000,8000",
                "--settle-frames", "auto", "--lag-probe-us", "2000",
                "--site", os.path.join(s, "site.json"), "--scene", os.path.join(s, "scene.json"), "--basis", self.basis,
                "--radiometry", os.path.join(s, "recording", "radiometry.json"), "--duration", "2", "--json", "--out", out)
        self.assertEqual(p.returncode, 1, p.stderr[-2000:])
        self.assertIn("no bracket gave a sky", p.stderr)
        self.assertIn("the sky table wants 768x768", p.stderr)
        # Said once when it starts, not only at the end.
        self.assertIn("live: bracket 1 none: bracket refused", p.stderr)
        j = last_json(p)
        self.assertGreater(j["brackets"], 0)
        self.assertEqual(j["measured"], 0)
        self.assertEqual(j["none"], j["brackets"])
        with open(os.path.join(out, "report.md")) as f:
            notes = [l for l in f if l.startswith("- bracket")]
        self.assertGreater(len(notes), 0)
        self.assertLessEqual(len(notes), 200)
        self.assertTrue(os.path.getsize(os.path.join(out, "sky.svg")) > 0)
        # The camera fails as fast as it can: the per-bracket plot is binned to at most 640
        # ticks however many brackets came (one rect per bracket before 2026-12-14).
        with open(os.path.join(out, "timing.svg")) as f:
            svg = f.read()
        self.assertLessEqual(svg.count("<rect"), 640 + 2, j["brackets"])  # + background and frame
        if j["brackets"] > 640:
            self.assertIn("%d brackets in 640 bins" % j["brackets"], svg)
        lag = "sky camera exposure lag 2 frame(s) at 2000 us (free-running): settle 3 frame(s)"
        self.assertIn(lag, p.stderr)
        with open(os.path.join(out, "report.md")) as f:
            self.assertIn(lag, f.read())
        # auto needs a camera whose exposure it can set; the probe's exposure needs auto.
        p = run("live", "--sky", "replay:" + os.path.join(s, "recording"), "--settle-frames", "auto", "--basis", self.basis,
                "--out", out)
        self.assertEqual(p.returncode, 2)
        self.assertIn("needs a live sky camera", p.stderr)
        p = run("live", "--sky", "v4l2-fake:32x16", "--lag-probe-us", "2000", "--basis", self.basis, "--out", out)
        self.assertEqual(p.returncode, 2)
        self.assertIn("--lag-probe-us needs --settle-frames auto", p.stderr)

    def test_register_finds_the_sky_cameras_heading_from_a_recorded_sun_track(self):
        # 30 minutes of clear sky, one 3-exposure bracket a minute, the camera turned to heading
        # 37.25 deg (its image's top edge): the sun found in every bracket, against our SPA.
        import math
        H = math.radians(37.25)
        top = (math.sin(H), math.cos(H), 0.0)
        y = (-top[0], -top[1], 0.0)
        x = (y[1], -y[0], 0.0)  # y x up
        R = ",".join("%.15f" % v for v in (x[0], y[0], 0, x[1], y[1], 0, 0, 0, 1))
        rec = os.path.join(self.tmp.name, "track")
        p = run("sky", "record", "--model", os.path.join(self.session, "sky.cameramodel"), "--R-enu-cam", R,
                "--lat", "34.47", "--lon", "135.81", "--height", "140", "--time", "2026-06-21T09:00:00+09:00",
                "--interval-s", "60", "--brackets", "31", "--exposures-us", "2,40,800", "--dome", "geodesic:2",
                "--out", rec)
        self.assertEqual(p.returncode, 0, p.stderr)
        out = os.path.join(self.tmp.name, "reg.json")
        # 768 px across 200 deg: a sun centroid to ~0.09 deg, a 7-deg track: the heading to ~0.2 deg
        # (1 sigma, what the solver reports); its actual error is far smaller.
        p = run("register", "--site", os.path.join(self.session, "site.json"), "--recording", rec, "--sun-sigma-deg", "0.09",
                "--max-heading-sigma-deg", "0.3", "--out", out, "--json")
        self.assertEqual(p.returncode, 0, p.stderr)
        sky = last_json(p)["sky_camera"]
        self.assertEqual(sky["status"], "ok")
        self.assertLess(abs(sky["heading_deg"] - 37.25), 0.05)
        self.assertEqual(len(sky["brackets"]), 31)
        self.assertTrue(all(b["sun"] for b in sky["brackets"]))
        # The demo's own sky: the disc in 4 brackets over 15 minutes: refused, the file says why.
        p = run("register", "--site", os.path.join(self.session, "site.json"), "--recording",
                os.path.join(self.session, "recording"), "--out", out, "--json")
        self.assertEqual(p.returncode, 1, p.stderr)
        j = json.loads(read_text(out))
        self.assertNotEqual(j["sky_camera"]["status"], "ok")
        self.assertTrue(j["sky_camera"]["message"])
        # ... while the HMD's pose is found in every frame of its camera, each with its sigmas.
        h = j["hmd_poses"]
        self.assertEqual(h["frames"], 21)
        self.assertEqual(h["posed"], 21)
        for pose in h["poses"]:
            self.assertEqual(pose["status"], "ok")
            self.assertLess(pose["rms_px"], 1.0)
            self.assertLess(max(pose["position_sigma_m"]), 0.05)

    def test_bad_inputs_get_a_clear_message(self):
        out = os.path.join(self.tmp.name, "bad")
        p = run("replay", os.path.join(self.session, "recording"), "--scene", os.path.join(self.session, "scene.json"),
                "--basis", self.basis, "--sky-model", os.path.join(self.session, "sky.cameramodel"), "--out", out)
        self.assertEqual(p.returncode, 2, p.stderr)  # --scene needs the site's surveyed tags
        self.assertIn("--site", p.stderr)
        p = self.replay(os.path.join(self.session, "recording"), out, "--hmd-camera", "cam7")
        self.assertEqual(p.returncode, 1)
        self.assertIn("cam7", p.stderr)


class SimulateTagsLost(unittest.TestCase):
    """`session simulate --tags-lost-every S --tags-lost-for S`: HMD frames looking away from every
    tag (test data for the pose tracker's lost-and-found path); without it the output is the demo's."""

    def simulate(self, out, *extra):
        cams = os.path.join(ROOT, "fixtures", "camera-models")
        return run("session", "simulate", "--model", os.path.join(cams, "allsky768-stereographic.cameramodel"),
                   "--hmd-model", os.path.join(cams, "hmd1280-opencv8.cameramodel"), "--lat", "34.47", "--lon", "135.81",
                   "--time", "2026-06-21T09:00:00+09:00", "--brackets", "1", "--hmd-frames", "4", "--hmd-supersample", "1",
                   "--no-noise", "--dome", "geodesic:2", "--out", out, *extra)

    def test_the_frames_in_the_stretch_show_no_tag_and_say_so(self):
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "s")
            p = self.simulate(out, "--tags-lost-every", "2", "--tags-lost-for", "1")
            self.assertEqual(p.returncode, 0, p.stderr)
            truth = read_jsonl(os.path.join(out, "recording", "hmd_truth.jsonl"))
            self.assertEqual(len(truth), 4)
            # Frames 0.5 s apart after the bracket (~0.44 s): t mod 2 >= 1 for the last two.
            self.assertEqual([t.get("tags_in_view", True) for t in truth], [True, True, False, False])
            for t in truth:
                jpg = os.path.join(out, "recording", "cam1", "data", "%d.jpg" % t["wall_ns"])
                d = run("detect", "--tags", "tag36h11", jpg, "--json")
                self.assertEqual(d.returncode, 0, d.stderr)
                found = len(last_json(d)["detections"])
                if t.get("tags_in_view", True):
                    self.assertGreaterEqual(found, 4)
                else:
                    self.assertEqual(found, 0)

    def test_a_stretch_longer_than_its_period_is_refused_before_anything_is_written(self):
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "s")
            p = self.simulate(out, "--tags-lost-every", "2", "--tags-lost-for", "3")
            self.assertEqual(p.returncode, 2)
            self.assertIn("--tags-lost-for 3 must be shorter than --tags-lost-every 2", p.stderr)
            self.assertFalse(os.path.exists(out))
            p = self.simulate(out, "--tags-lost-every", "2")
            self.assertEqual(p.returncode, 2)
            self.assertIn("--tags-lost-for", p.stderr)


if __name__ == "__main__":
    SKYSHADE, ROOT = sys.argv[1], sys.argv[2]
    BASIS = sys.argv[3] if len(sys.argv) > 3 else None  # the demo's basis, baked by CTest's fixture
    unittest.main(argv=[sys.argv[0]], verbosity=2)
