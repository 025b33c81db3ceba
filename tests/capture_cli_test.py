#!/usr/bin/python3
"""CLI contract of `skyshade capture` and `skyshade recording check` (issue 4), from outside.

Records from the in-memory UVC device (v4l2-fake:, test-only) through the real V4L2 loop and
from a replay, checks with `recording check --json`, damages frames, interrupts with SIGINT.

usage: capture_cli_test.py SKYSHADE
"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest

SKYSHADE = None


def run(*args, timeout=120):
    return subprocess.run([SKYSHADE, *args], capture_output=True, text=True, timeout=timeout)


def last_json(r):
    lines = [l for l in r.stdout.splitlines() if l.strip()]
    return json.loads(lines[-1])


def index_rows(rec, cam="cam0"):
    with open(os.path.join(rec, cam, "data.csv")) as f:
        return [row for row in csv.reader(f) if row and not row[0].startswith("#")]


def crc32c(data):
    """CRC-32C (Castagnoli), as the index's line checksum."""
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def with_fields(line, edits):
    """An index line with fields replaced and its line checksum recomputed (a line the checksum
    passes: only its values can be refused)."""
    f = line.rstrip("\n").split(",")
    for k, v in edits.items():
        f[k] = v
    body = ",".join(f[:-1]) + ","
    return body + "%08x" % crc32c(body.encode())


class Capture(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory(prefix="skyshade-capture-cli-")
        self.dir = self.tmp.name

    def tearDown(self):
        self.tmp.cleanup()

    def capture(self, *args):
        return run("capture", "--min-free-mb", "1", *args)

    def test_record_check_replay_damage(self):
        rec = os.path.join(self.dir, "rec")
        r = self.capture("--camera", "v4l2-fake:64x48", "--pixel-format", "Mono16", "--frames", "20",
                         "--out", rec, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = last_json(r)
        self.assertEqual(j["frames_written"], 20)
        self.assertEqual(j["stopped_by"], "frames")
        self.assertIn("fps", r.stderr)  # progress line
        self.assertIn("saturation", r.stderr)

        r = run("recording", "check", rec, "--json")
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        c = last_json(r)
        self.assertEqual(c["frames"], 20)
        self.assertEqual(c["good_frames"], 20)
        self.assertEqual(c["damaged"], 0)
        self.assertEqual(len(c["cameras"]), 1)
        self.assertEqual(c["cameras"][0]["camera_id"], "v4l2:/dev/video-fake0")

        # Replay into a second recording: the same pixel checksums, in the same order.
        rec2 = os.path.join(self.dir, "rec2")
        r = self.capture("--camera", "replay:" + rec, "--out", rec2, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertEqual(last_json(r)["stopped_by"], "end of stream")
        self.assertEqual(last_json(r)["frames_written"], 20)
        a = [(row[2], row[16], row[17]) for row in index_rows(rec)]
        b = [(row[2], row[16], row[17]) for row in index_rows(rec2)]
        self.assertEqual(a, b)

        # Damage one frame (truncate its PNG) and delete another: exit 1, both named.
        rows = index_rows(rec2)
        bad1 = os.path.join(rec2, "cam0", "data", rows[4][1])
        with open(bad1, "r+b") as f:
            f.truncate(100)
        os.remove(os.path.join(rec2, "cam0", "data", rows[9][1]))
        r = run("recording", "check", rec2, "--json")
        self.assertEqual(r.returncode, 1, r.stdout)
        c = last_json(r)
        self.assertEqual(c["damaged"], 2)
        self.assertEqual(c["good_frames"], 18)
        self.assertEqual(c["frames"], 20)
        self.assertEqual(sorted(d["file"] for d in c["damage"]), sorted([rows[4][1], rows[9][1]]))
        self.assertIn("DAMAGED", r.stdout)

        # Replaying the damaged recording records the damage as Corrupt, never as good.
        rec3 = os.path.join(self.dir, "rec3")
        r = self.capture("--camera", "replay:" + rec2, "--out", rec3, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = last_json(r)
        self.assertEqual(j["frames_seen"], 20)
        self.assertEqual(j["frames_not_good"], 2)
        statuses = [row[15] for row in index_rows(rec3)]
        self.assertEqual(statuses.count("corrupt"), 2)
        r = run("recording", "check", rec3, "--json")
        self.assertEqual(r.returncode, 0)
        self.assertEqual(last_json(r)["good_frames"], 18)

    def test_mjpeg_keeps_the_camera_bytes(self):
        rec = os.path.join(self.dir, "mjpeg")
        r = self.capture("--camera", "v4l2-fake:64x48", "--pixel-format", "MJPEG", "--frames", "5",
                         "--out", rec, "--json", "--durability", "kernel")
        self.assertEqual(r.returncode, 0, r.stderr)
        rows = index_rows(rec)
        self.assertEqual(len(rows), 5)
        for row in rows:
            self.assertTrue(row[1].endswith(".jpg"))
            with open(os.path.join(rec, "cam0", "data", row[1]), "rb") as f:
                data = f.read()
            self.assertEqual(data[:2], b"\xff\xd8")
            self.assertEqual(len(data), int(row[16]))
        self.assertIn("saturation n/a", r.stderr)

    def test_sigint_ends_cleanly(self):
        rec = os.path.join(self.dir, "sigint")
        p = subprocess.Popen([SKYSHADE, "capture", "--camera", "v4l2-fake:32x16", "--pixel-format", "Mono8",
                              "--out", rec, "--json", "--min-free-mb", "1", "--durability", "kernel"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        index = os.path.join(rec, "cam0", "data.csv")
        for _ in range(400):
            if os.path.exists(index) and len(index_rows(rec)) >= 10:
                break
            time.sleep(0.02)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
        self.assertEqual(p.returncode, 0, err)
        j = json.loads(out.strip().splitlines()[-1])
        self.assertEqual(j["stopped_by"], "interrupt")
        self.assertGreaterEqual(j["frames_written"], 10)
        self.assertEqual(j["frames_written"] + j["dropped_queue_full"], j["frames_seen"])
        r = run("recording", "check", rec, "--json")
        self.assertEqual(r.returncode, 0)
        c = last_json(r)
        self.assertEqual(c["frames"], j["frames_written"])
        self.assertTrue(c["closed"])

    def test_settle_frames_auto_measures_the_lag_first(self):
        # The fake sensor applies an exposure 2 frames late; its driver queue holds 4 more.
        rec = os.path.join(self.dir, "lag")
        r = self.capture("--camera", "v4l2-fake:32x16:lag=2", "--pixel-format", "Mono8", "--exposures-us",
                         "1000,4000,8000", "--settle-frames", "auto", "--lag-probe-us", "2000", "--frames", "9",
                         "--out", rec, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = last_json(r)
        lag = j["exposure_lag"]
        self.assertEqual(lag["lag_frames"], 2)  # the sensor's: the queued frames are stamped at capture
        self.assertEqual(lag["step_lags"], [lag["lag_frames"]] * 4)
        self.assertEqual(j["settle_frames"], lag["lag_frames"] + 1)  # free-running: one more
        self.assertAlmostEqual(lag["low_level"], 32 / 255)
        self.assertIn("exposure lag", r.stderr)
        with open(os.path.join(rec, "session.json")) as f:
            settings = json.load(f)["cameras"][0]["settings"]
        self.assertEqual(settings["bracket_settle_frames"], str(j["settle_frames"]))
        self.assertEqual(settings["exposure_lag_frames"], str(lag["lag_frames"]))
        c = last_json(run("recording", "check", rec, "--json"))
        self.assertTrue(c["ok"])
        self.assertEqual(c["good_frames"], 9)
        # A scene that does not follow the exposure (the cycled test images) is refused before
        # any recording exists.
        bad = os.path.join(self.dir, "nolag")
        r = self.capture("--camera", "v4l2-fake:32x16", "--pixel-format", "Mono8", "--exposures-us", "1000,4000",
                         "--settle-frames", "auto", "--frames", "4", "--out", bad)
        self.assertEqual(r.returncode, 1)
        self.assertIn("does not follow the exposure", r.stderr)
        self.assertFalse(os.path.exists(bad))
        # A fixed count is taken as given.
        fixed = os.path.join(self.dir, "fixed")
        r = self.capture("--camera", "v4l2-fake:32x16:lag=0", "--pixel-format", "Mono8", "--exposures-us", "1000,4000",
                         "--settle-frames", "3", "--frames", "4", "--out", fixed, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertEqual(last_json(r)["settle_frames"], 3)
        self.assertNotIn("exposure_lag", last_json(r))
        # Usage errors.
        for args in (["--settle-frames", "2"], ["--exposures-us", "1000", "--settle-frames", "x"],
                     ["--exposures-us", "1000", "--settle-frames", "-1"],
                     ["--exposures-us", "1000", "--lag-probe-us", "500"]):
            r = self.capture("--camera", "v4l2-fake:32x16", "--frames", "1", "--out", os.path.join(self.dir, "u"), *args)
            self.assertEqual(r.returncode, 2, (args, r.stderr))
        r = self.capture("--camera", "v4l2-fake:32x16:lag=x", "--frames", "1", "--out", os.path.join(self.dir, "v"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("lag=N", r.stderr)

    def test_errors(self):
        r = self.capture("--camera", "v4l2-fake:32x16")
        self.assertEqual(r.returncode, 2, "missing --out is a usage error")
        r = self.capture("--camera", "usb:1", "--out", os.path.join(self.dir, "x"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("usb:1", r.stderr)
        r = self.capture("--camera", "v4l2-fake:32x16", "--pixel-format", "Bogus", "--out", os.path.join(self.dir, "y"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("Bogus", r.stderr)
        r = run("recording", "check", os.path.join(self.dir, "nothing"), "--json")
        self.assertEqual(r.returncode, 1)
        self.assertIn("session.json", r.stderr)
        self.assertEqual(run("recording").returncode, 2)
        self.assertEqual(run("recording", "fix", self.dir).returncode, 2)
        # An existing recording is never overwritten.
        rec = os.path.join(self.dir, "once")
        self.assertEqual(self.capture("--camera", "v4l2-fake:32x16", "--frames", "2", "--out", rec).returncode, 0)
        r = self.capture("--camera", "v4l2-fake:32x16", "--frames", "2", "--out", rec)
        self.assertEqual(r.returncode, 1)
        self.assertIn("already holds a recording", r.stderr)

    def test_issue28_refusals(self):
        # A fake device too large to render: a clear exit 1, not std::bad_alloc (exit 70).
        r = self.capture("--camera", "v4l2-fake:100000x100000", "--frames", "1", "--out", os.path.join(self.dir, "big"))
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("100000x100000", r.stderr)
        # --frames 0 / --duration 0 never stopped: refused; leaving them out means "until Ctrl-C".
        for opt in ("--frames", "--duration"):
            r = self.capture("--camera", "v4l2-fake:32x16", opt, "0", "--out", os.path.join(self.dir, "zero"))
            self.assertEqual(r.returncode, 2, opt + ": " + r.stderr)
            self.assertIn(opt, r.stderr)
        rec = os.path.join(self.dir, "rec")
        self.assertEqual(self.capture("--camera", "v4l2-fake:32x16", "--frames", "3", "--out", rec).returncode, 0)
        # An output that is, or is inside, the recording read.
        for out in (rec, os.path.join(rec, "cam0"), os.path.join(rec, "x", "..", "y")):
            r = run("replay", rec, "--out", out)
            self.assertEqual(r.returncode, 2, out + ": " + r.stderr)
            self.assertIn("the input", r.stderr)
            r = self.capture("--camera", "replay:" + rec, "--out", out)
            self.assertEqual(r.returncode, 2, out + ": " + r.stderr)
        self.assertFalse(os.path.exists(os.path.join(rec, "y")))
        # A frame path that is a directory or a FIFO: damaged (exit 1), named, never an exception.
        rows = index_rows(rec)
        as_dir = os.path.join(rec, "cam0", "data", rows[0][1])
        os.remove(as_dir)
        os.mkdir(as_dir)
        as_fifo = os.path.join(rec, "cam0", "data", rows[1][1])
        os.remove(as_fifo)
        os.mkfifo(as_fifo)
        r = run("recording", "check", rec, "--json", timeout=30)
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("is a directory", r.stdout)
        self.assertIn("is a FIFO", r.stdout)
        self.assertEqual(last_json(r)["damaged"], 2)


    def test_issue28_check_refuses_silent_nonsense(self):
        """Each of these said OK (exit 0, no word) before: now exit 1 naming the file and the why."""
        base = os.path.join(self.dir, "base")
        r = self.capture("--camera", "v4l2-fake:64x48", "--frames", "5", "--out", base, "--durability", "kernel")
        self.assertEqual(r.returncode, 0, r.stderr)

        def damaged(name, damage):
            rec = os.path.join(self.dir, name)
            shutil.copytree(base, rec)
            damage(rec)
            r = run("recording", "check", rec, "--json", timeout=60)
            self.assertEqual(r.returncode, 1, name + ": " + r.stdout + r.stderr)
            self.assertIn("DAMAGED", r.stdout, name)
            return r, last_json(r)

        index = lambda rec: os.path.join(rec, "cam0", "data.csv")

        def lines(rec):
            with open(index(rec)) as f:
                return f.readlines()

        def write(rec, ls):
            with open(index(rec), "w") as f:
                f.write("".join(l if l.endswith("\n") else l + "\n" for l in ls))

        # 1. cam0's index missing, empty or a directory: its 5 frames were never checked.
        r, j = damaged("noindex", lambda rec: os.remove(index(rec)))
        self.assertIn("cam0/data.csv: missing", r.stdout)
        self.assertIn("5 files in cam0/data/ not checked", r.stdout)
        self.assertEqual(j["cameras"][0]["problems"], [j["damage"][0]["why"]])
        r, j = damaged("emptyindex", lambda rec: open(index(rec), "w").close())
        self.assertIn("cam0/data.csv: empty", r.stdout)
        r, j = damaged("dirindex", lambda rec: (os.remove(index(rec)), os.mkdir(index(rec))))
        self.assertIn("is a directory", r.stdout)
        self.assertIn("data.csv", r.stdout)

        # 2. No camera in session.json (while cam0/ holds frames: a warning names it).
        def no_cameras(rec):
            with open(os.path.join(rec, "session.json")) as f:
                s = json.load(f)
            s["cameras"] = []
            with open(os.path.join(rec, "session.json"), "w") as f:
                json.dump(s, f)
        r, j = damaged("nocameras", no_cameras)
        self.assertIn("'cameras' is empty", r.stdout)
        self.assertTrue(any("cam0/" in w for w in j["warnings"]), j["warnings"])
        self.assertIn("warning: cam0/: a camera folder session.json does not list", r.stderr)

        # 3. A camera folder missing, or listed twice.
        r, j = damaged("nofolder", lambda rec: shutil.rmtree(os.path.join(rec, "cam0")))
        self.assertIn("cam0/: missing", r.stdout)

        def twice(rec):
            with open(os.path.join(rec, "session.json")) as f:
                s = json.load(f)
            s["cameras"].append(s["cameras"][0])
            with open(os.path.join(rec, "session.json"), "w") as f:
                json.dump(s, f)
        r, j = damaged("twice", twice)
        self.assertIn("lists 'cam0' again", r.stdout)
        self.assertEqual(len(j["cameras"]), 1)
        self.assertEqual(j["frames"], 5, "cam0 read once")

        # 4. The same frame twice in the index.
        r, j = damaged("duplicate", lambda rec: write(rec, lines(rec) + [lines(rec)[2]]))
        self.assertEqual(j["cameras"][0]["duplicates"], 1)
        self.assertEqual(j["damage"][0]["line"], 7)
        self.assertIn("the frame of line 3 again", j["damage"][0]["why"])

        # 5. Impossible values in lines whose checksums hold: every one reported, not only the first.
        def values(rec):
            ls = lines(rec)
            ls[1] = with_fields(ls[1], {7: "nan"})
            ls[2] = with_fields(ls[2], {8: "-1"})
            ls[3] = with_fields(ls[3], {6: "99"})
            ls[4] = with_fields(ls[4], {13: "-20"})
            ls[5] = with_fields(ls[5], {10: "0", 7: "0", 8: "0"})  # bracketed, no exposure (last line)
            write(rec, ls)
        r, j = damaged("values", values)
        bad = j["cameras"][0]["bad_index_lines"]
        self.assertEqual(len(bad), 5, bad)
        for text in ("data.csv:2: exposure_requested_s nan", "data.csv:3: exposure_readback_s -1",
                     "data.csv:4: bits_per_sample 99 (must be 1..16 for Mono16)", "data.csv:5: host_monotonic_ns -20",
                     "data.csv:6: exposure 0 s in bracket"):
            self.assertTrue(any(text in b for b in bad), text + " not in " + repr(bad))
        self.assertFalse(j["cameras"][0]["torn_tail"], "a last line whose checksum holds is not torn")
        self.assertEqual(j["damaged"], 5)

        # The recording as recorded is still OK, with no warnings.
        r = run("recording", "check", base, "--json")
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertEqual(last_json(r)["warnings"], [])


if __name__ == "__main__":
    SKYSHADE = sys.argv.pop(1)
    unittest.main()
