#!/usr/bin/python3
"""The CLI contracts of the foundation issue, checked from outside by running `skyshade`.

usage: cli_contract_test.py SKYSHADE REPO_ROOT
"""
import json
import math
import os
import subprocess
import sys
import tempfile
import unittest

SKYSHADE = None
ROOT = None


def run(*args, stdin=""):
    return subprocess.run([SKYSHADE, *args], input=stdin, capture_output=True, text=True, timeout=120)


def under_asan():
    """True when the skyshade under test links AddressSanitizer (the ASan + UBSan suite)."""
    r = subprocess.run(["ldd", SKYSHADE], capture_output=True, text=True)
    return "libasan" in r.stdout


def model(name):
    return os.path.join(ROOT, "fixtures", "camera-models", name)


SMALL = "allsky768-stereographic.cameramodel"  # 768 x 768, 190 deg: the cheap all-sky camera


class Help(unittest.TestCase):
    def test_lists_subcommands(self):
        r = run("help")
        self.assertEqual(r.returncode, 0)
        for c in ("model", "sun", "dome", "site", "demo"):
            self.assertIn(c, r.stdout)
        self.assertEqual(run().returncode, 0, "no arguments prints help")

    def test_unknown_command_is_a_usage_error(self):
        r = run("frobnicate")
        self.assertEqual(r.returncode, 2)
        self.assertIn("frobnicate", r.stderr)
        self.assertEqual(run("help", "frobnicate").returncode, 2)
        r = run("sun", "--lat", "1", "--bogus", "2")
        self.assertEqual(r.returncode, 2)
        self.assertIn("--bogus", r.stderr)

    def test_help_after_a_command_prints_its_usage(self):
        for args in (("board", "--help"), ("sun", "--lat", "1", "-h"), ("live", "--help")):
            r = run(*args)
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertTrue(r.stdout.startswith("usage: skyshade " + args[0]), r.stdout)
            self.assertEqual(r.stdout, run("help", args[0]).stdout)


class Model(unittest.TestCase):
    def test_info_json(self):
        r = run("model", "info", model("figueroa-splined.cameramodel"), "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.strip().splitlines()[-1])
        self.assertEqual(j["lensmodel"], "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170")
        self.assertEqual(j["imagersize"], [6016, 4016])
        self.assertEqual(j["intrinsics_count"], 1204)
        r = run("model", "info", model("figueroa-opencv8.cameramodel"))
        self.assertEqual(r.returncode, 0)
        self.assertIn("LENSMODEL_OPENCV8", r.stdout)
        self.assertIn("6016 x 4016", r.stdout)

    def test_project_marks_what_cannot_project(self):
        r = run("model", "project", model("figueroa-opencv8.cameramodel"),
                stdin="0 0 1\n0 0 -1\nnan 0 1\n# comment\n\n0.1 0.2 1\n")
        self.assertEqual(r.returncode, 0, r.stderr)
        lines = r.stdout.splitlines()
        self.assertEqual(len(lines), 4)
        u, v = map(float, lines[0].split())
        self.assertAlmostEqual(u, 3004.686823, places=6)
        self.assertAlmostEqual(v, 1997.377253, places=6)
        self.assertEqual(lines[1], "nan nan")
        self.assertEqual(lines[2], "nan nan")

    def test_unproject_writes_unit_vectors(self):
        r = run("model", "unproject", model("fisheye200-splined.cameramodel"), stdin="1023.5 1023.5\n100 1000\n")
        self.assertEqual(r.returncode, 0, r.stderr)
        for line in r.stdout.splitlines():
            x, y, z = map(float, line.split())
            self.assertAlmostEqual(math.sqrt(x * x + y * y + z * z), 1.0, places=12)

    def test_bad_stdin_is_refused_with_its_line(self):
        r = run("model", "project", model("figueroa-opencv8.cameramodel"), stdin="0 0 1\n1 2\n")
        self.assertEqual(r.returncode, 1)
        self.assertIn("line 2", r.stderr)
        r = run("model", "unproject", model("figueroa-opencv8.cameramodel"), stdin="1 two\n")
        self.assertEqual(r.returncode, 1)
        self.assertIn("two", r.stderr)
        # Points as arguments would be ignored while it waits on stdin: refused, naming them.
        r = run("model", "project", model("figueroa-opencv8.cameramodel"), "0", "0", "1")
        self.assertEqual(r.returncode, 2)
        self.assertIn("unexpected argument '0'", r.stderr)
        self.assertIn("stdin", r.stderr)

    def test_bad_files(self):
        with tempfile.TemporaryDirectory() as d:
            garbled = os.path.join(d, "garbled.cameramodel")
            with open(garbled, "w") as f:
                f.write("{ this is not a model")
            r = run("model", "info", garbled)
            self.assertEqual(r.returncode, 1)
            self.assertIn(garbled, r.stderr)
            r = run("model", "info", os.path.join(d, "missing.cameramodel"))
            self.assertEqual(r.returncode, 1)
            self.assertIn("cannot open", r.stderr)
            truncated = os.path.join(d, "truncated.cameramodel")
            with open(model("figueroa-splined.cameramodel")) as f, open(truncated, "w") as g:
                g.write(f.read()[:3000])
            self.assertEqual(run("model", "info", truncated).returncode, 1)


def write_png(path, w, h, value=128):
    """An 8-bit grey PNG of w x h pixels, written without any library."""
    import struct
    import zlib

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    z = zlib.compressobj(9)
    row = b"\x00" + bytes([value]) * w
    idat = b"".join(z.compress(row) for _ in range(h)) + z.flush()  # streamed: 30000 x 30000 is 900 MB raw
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
                + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


def splined_model_text(config, nx, ny):
    intrinsics = ", ".join(["100", "100", "50", "50"] + ["0"] * (2 * nx * ny))
    return ("{ 'lensmodel': 'LENSMODEL_SPLINED_STEREOGRAPHIC_%s', 'intrinsics': [%s],"
            " 'imagersize': [100, 100], 'extrinsics': [0, 0, 0, 0, 0, 0] }\n" % (config, intrinsics))


class UntrustedInputs(unittest.TestCase):
    """Issue 28: hostile files and options end in exit 1 (or 2) with a message, never a signal,
    an uncaught exception (70), a hang or a write where it must not."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.d = self.tmp.name

    def tearDown(self):
        self.tmp.cleanup()

    def path(self, name):
        return os.path.join(self.d, name)

    def expect_refused(self, r, *fragments, code=1):
        self.assertEqual(r.returncode, code, r.stderr)
        for f in fragments:
            self.assertIn(f, r.stderr)

    def test_model_info_refuses_splines_outside_mrcals_domain(self):
        for order in (0, 1, 4):
            p = self.path(f"order{order}.cameramodel")
            with open(p, "w") as f:
                f.write(splined_model_text(f"order={order}_Nx=10_Ny=10_fov_x_deg=100", 10, 10))
            self.expect_refused(run("model", "info", p), p, f"spline order {order}")

    def test_model_info_refuses_a_huge_number(self):
        p = self.path("huge.cameramodel")
        with open(p, "w") as f:
            f.write("{ 'lensmodel': 'LENSMODEL_PINHOLE', 'intrinsics': [500, 500, 320, " + "3" * 16_000_000 +
                    "], 'imagersize': [640, 480], 'extrinsics': [0, 0, 0, 0, 0, 0] }\n")
        self.expect_refused(run("model", "info", p), p, "token longer than")

    def test_model_reader_takes_only_bounded_regular_files(self):
        big = self.path("big.cameramodel")
        with open(big, "w") as f:
            f.truncate(2_500_000_000)  # sparse: refused from its size, not read
        self.expect_refused(run("model", "info", big), big, "too large")
        self.expect_refused(run("model", "info", "/dev/zero"), "/dev/zero", "character device")
        fifo = self.path("model.fifo")
        os.mkfifo(fifo)
        self.expect_refused(subprocess.run([SKYSHADE, "model", "info", fifo], capture_output=True, text=True,
                                           timeout=20), fifo, "FIFO")

    def test_model_copy_never_replaces_a_device_or_fifo(self):
        fifo = self.path("out.fifo")
        os.mkfifo(fifo)
        good = model("figueroa-opencv8.cameramodel")
        for target in ("/dev/full", fifo):
            self.expect_refused(run("model", "copy", good, target), target, "not a regular file")
        self.assertTrue(os.path.exists("/dev/full") and not os.path.isfile("/dev/full"))
        import stat
        self.assertTrue(stat.S_ISFIFO(os.stat(fifo).st_mode))

    def calibrate(self, lensmodel):
        vnl = self.path("corners.vnl")
        with open(vnl, "w") as f:
            f.write("# filename x y weight\n")
            for v in range(3):
                for y in range(2):
                    for x in range(2):
                        f.write(f"view{v}.png {40 + 10 * x + v} {40 + 10 * y} 1\n")
        return run("calibrate", "--corners", vnl, "--imagersize", "100", "100", "--object-spacing", "0.1",
                   "--object-width-n", "2", "--object-height-n", "2", "--corners-cache-has-weights",
                   "--lensmodel", lensmodel, "--out", self.path("out.cameramodel"))

    def test_calibrate_refuses_splines_outside_the_domain_and_too_many_knots(self):
        r = self.calibrate("LENSMODEL_SPLINED_STEREOGRAPHIC_order=4_Nx=30_Ny=20_fov_x_deg=170")
        self.expect_refused(r, "spline order 4")
        r = self.calibrate("LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=400_Ny=300_fov_x_deg=170")
        self.expect_refused(r, "knots", "400")
        self.assertFalse(os.path.exists(self.path("out.cameramodel")))

    def test_calibrate_names_the_file_and_the_wrapped_value(self):
        # The issue's misleading messages: a corners file without views was blamed on the views
        # captured, and fov_x_deg=-170 ran 7 s, then blamed fx on a model printed as 65366.
        for name, text in [("empty.vnl", ""), ("comments.vnl", "# filename x y weight\n# nothing else\n")]:
            vnl = self.path(name)
            with open(vnl, "w") as f:
                f.write(text)
            r = run("calibrate", "--corners", vnl, "--imagersize", "100", "100", "--object-spacing", "0.1",
                    "--object-width-n", "10", "--lensmodel", "LENSMODEL_OPENCV4", "--out", self.path("m.cameramodel"))
            self.expect_refused(r, vnl, "holds no views")
        r = self.calibrate("LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=-170")
        self.expect_refused(r, "fov_x_deg=-170 is not a whole number in [0, 65535] (mrcal 2.2 reads it as 65366)")
        self.assertNotIn("fx=", r.stderr)

    def test_detect_refuses_images_too_small_for_a_tag(self):
        board = self.path("board")
        self.assertEqual(run("board", "--cols", "2", "--rows", "2", "--out", board).returncode, 0)
        board_json = [os.path.join(board, f) for f in os.listdir(board) if f.endswith(".json")][0]
        for w, h in ((1, 1), (100, 2), (30000, 1)):
            p = self.path(f"tiny-{w}x{h}.png")
            write_png(p, w, h)
            self.expect_refused(run("detect", "--tags", "tag36h11", p), p, f"{w} x {h} px", "too small")
            r = run("detect", "--board", board_json, "--images", p, "--out", self.path("c.vnl"), "--quiet")
            self.expect_refused(r, p, "too small")

    def test_detect_refuses_a_huge_image_before_decoding(self):
        p = self.path("huge.png")
        write_png(p, 30000, 30000, 0)  # 900 megapixels, a small file
        # 2 GB of address space proves it is refused before decoding; AddressSanitizer reserves
        # terabytes of shadow memory at start, so under ASan the limit would only kill it.
        limit = [] if under_asan() else ["prlimit", "--as=2000000000"]
        r = subprocess.run(limit + [SKYSHADE, "detect", "--tags", "tag36h11", p],
                           capture_output=True, text=True, timeout=60)
        self.expect_refused(r, p, "30000 x 30000 px", "--max-image-pixels")
        r = run("detect", "--tags", "tag36h11", p, "--max-image-pixels", "0")
        self.expect_refused(r, "--max-image-pixels", code=2)

    def test_sun_track_rows_are_refused_or_counted_never_dropped(self):
        site = os.path.join(ROOT, "fixtures", "demo-session", "site.json")
        header = "wall_time_iso8601,x_cam,y_cam,z_cam,sigma_deg\n"
        rows = [f"2026-06-21T{9 + k // 6:02d}:{(k % 6) * 10:02d}:00+09:00,{0.1 * k},0.3,0.9,0.05\n" for k in range(12)]
        for bad, fragment in [("2026-06-21T12:00:00+09:00,0,0,0,0.05\n", "is zero"),
                              ("2026-06-21T12:00:00+09:00,0.1,0.2,0.9,-0.05\n", "sigma_deg must be > 0"),
                              ("2026-06-21T12:00:00+09:00,0x1,0.2,0.9,0.05\n", "'0x1'")]:
            track = self.path("track.csv")
            with open(track, "w") as f:
                f.write(header + "".join(rows[:3]) + bad + "".join(rows[3:]))
            r = run("register", "--site", site, "--sun-track", track, "--out", self.path("reg"))
            self.expect_refused(r, track + ":5:", fragment)
        # A NaN row is a frame without a sun: allowed, and counted in the output.
        track = self.path("nan.csv")
        with open(track, "w") as f:
            f.write(header + "".join(rows[:3]) + "2026-06-21T12:00:00+09:00,nan,nan,nan,0.05\n" + "".join(rows[3:]))
        r = run("register", "--site", site, "--sun-track", track, "--out", self.path("reg2"))
        self.assertIn("sightings not used: 1 not_finite", r.stderr)

    def test_detect_json_with_a_file_name_that_is_not_utf8(self):
        name = os.path.join(os.fsencode(self.d), b"view-\xff\xfe.png")
        write_png(name, 64, 64)
        r = subprocess.run([os.fsencode(SKYSHADE), b"detect", b"--tags", b"tag36h11", name, b"--json"],
                           capture_output=True, timeout=60)
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.decode().strip().splitlines()[-1])
        self.assertIn("\ufffd", j["image"])
        self.assertEqual(j["detections"], [])


SPA_ARGS = ["sun", "--lat", "39.742476", "--lon", "-105.1786", "--height", "1830.14", "--time",
            "2003-10-17T12:30:30-07:00", "--delta-t", "67", "--pressure", "820", "--temperature", "11"]


class Sun(unittest.TestCase):
    def test_spa_vector_json(self):
        r = run(*SPA_ARGS, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.strip().splitlines()[-1])
        self.assertAlmostEqual(j["zenith_deg"], 50.111622, delta=5e-7)
        self.assertAlmostEqual(j["azimuth_deg"], 194.340241, delta=5e-7)
        self.assertGreater(j["zenith_true_deg"], j["zenith_deg"])
        d = j["dir_enu"]
        self.assertAlmostEqual(sum(x * x for x in d), 1.0, places=12)
        self.assertAlmostEqual(math.degrees(math.asin(d[2])), 90 - j["zenith_deg"], places=9)

    def test_text_output(self):
        r = run(*SPA_ARGS)
        self.assertEqual(r.returncode, 0)
        self.assertIn("50.111622", r.stdout)
        self.assertIn("194.340241", r.stdout)

    def test_night_turns_refraction_off(self):
        r = run("sun", "--lat", "34.47", "--lon", "135.81", "--height", "100", "--time",
                "2026-06-21T00:00:00+09:00", "--json")
        j = json.loads(r.stdout)
        self.assertFalse(j["refraction_applied"])
        self.assertEqual(j["zenith_deg"], j["zenith_true_deg"])
        self.assertTrue(j["delta_t_estimated"])

    def test_refusals(self):
        base = ["sun", "--lat", "34", "--lon", "135", "--height", "0", "--time"]
        for args, fragment in [
            (["sun", "--lat", "95", "--lon", "0", "--height", "0", "--time", "2026-01-01T00:00Z"], "95"),
            (base + ["2026-01-01T00:00:00"], "offset"),
            (base + ["6001-01-01T00:00:00Z"], "range"),
            (base + ["2026-02-30T00:00:00Z"], "day"),
            (["sun", "--lat", "nan", "--lon", "0", "--height", "0", "--time", "2026-01-01T00:00Z"], "nan"),
            (["sun", "--lon", "0", "--height", "0", "--time", "2026-01-01T00:00Z"], "--lat"),
        ]:
            r = run(*args)
            self.assertNotEqual(r.returncode, 0, args)
            self.assertIn(fragment, r.stderr, args)


class Numbers(unittest.TestCase):
    """Issue 28: one checked number parser for every option. Decimal only, the whole text, finite,
    in range, integers exact; each refusal is a usage error (exit 2) naming the option."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.d = self.tmp.name

    def tearDown(self):
        self.tmp.cleanup()

    def expect_usage_error(self, args, *fragments):
        r = run(*args)
        self.assertEqual(r.returncode, 2, f"{args}: {r.stderr}")
        for f in fragments:
            self.assertIn(f, r.stderr, args)

    def test_decimal_only_and_the_whole_text(self):
        sun = ["sun", "--lon", "0", "--height", "0", "--time", "2026-01-01T00:00Z", "--lat"]
        for text in ("0x10", " 5", "5 ", "inf", "1e999", "5,0", "1_0", ""):
            self.expect_usage_error(sun + [text], "--lat", "'" + text + "'")
        self.assertEqual(run(*sun, "+34.5").returncode, 0)

    def test_integers_are_exact_and_in_range(self):
        out = os.path.join(self.d, "board")
        for opt, value in [("--cols", "6.5"), ("--rows", "1e1"), ("--first-id", "1099511627776"),
                           ("--cols", "0"), ("--cols", "-3")]:
            self.expect_usage_error(["board", "--layout", "aprilgrid", opt, value, "--out", out], opt, value)
        self.assertFalse(os.path.exists(out))
        image = os.path.join(self.d, "im.png")
        write_png(image, 64, 64)
        for opt, value in [("--threads", "-1"), ("--threads", "2.5"), ("--max-image-pixels", "1e6"),
                           ("--decimate", "0")]:
            self.expect_usage_error(["detect", "--tags", "tag36h11", image, opt, value], opt)
        self.expect_usage_error(["capture", "--camera", "v4l2-fake:32x16", "--frames", "2", "--queue-frames", "1.5",
                                 "--out", os.path.join(self.d, "rec")], "--queue-frames")
        self.expect_usage_error(["calibrate", "--corners", os.path.join(self.d, "none.vnl"), "--imagersize", "6016.5",
                                 "4016", "--lensmodel", "LENSMODEL_OPENCV8", "--object-spacing", "0.1",
                                 "--object-width-n", "10", "--out", os.path.join(self.d, "m")], "--imagersize W", "6016.5")

    def test_ranges_named_with_the_option(self):
        self.expect_usage_error(["sky", "record", "--model", model("figueroa-splined.cameramodel"), "--lat", "34",
                                 "--lon", "135", "--time", "2026-06-21T12:00:00+09:00", "--repeat-every", "0",
                                 "--out", os.path.join(self.d, "rec")], "--repeat-every")
        recording = os.path.join(ROOT, "fixtures", "demo-session", "recording")
        self.expect_usage_error(["replay", recording, "--out", os.path.join(self.d, "r"), "--budget-ms", "-1"],
                                "--budget-ms")
        self.expect_usage_error(["replay", recording, "--out", os.path.join(self.d, "r"), "--threads", "-2"],
                                "--threads")
        vnl = os.path.join(ROOT, "..", "shared", "external", "mrcal-figueroa", "cam0-corners.vnl")
        if os.path.exists(vnl):
            self.expect_usage_error(["calibrate", "--corners", vnl, "--corners-cache-has-weights", "--imagersize",
                                     "6016", "4016", "--lensmodel", "LENSMODEL_OPENCV8", "--object-spacing", "0.0588",
                                     "--object-width-n", "10", "--observed-pixel-uncertainty", "0",
                                     "--out", os.path.join(self.d, "m")], "--observed-pixel-uncertainty")

    def test_sky_record_noise_specs(self):
        """`sky record` (and `session simulate`, the same options) take the sensor as `sky simulate`
        does: the spec's gain and read noise in DN land in the recording's radiometry.json."""
        base = ["sky", "record", "--model", model("allsky768-stereographic.cameramodel"), "--lat", "34.47",
                "--lon", "135.81", "--time", "2026-06-21T12:00:00+09:00", "--brackets", "1",
                "--exposures-us", "100,1000", "--dome", "geodesic:2"]
        for bad in ("10000,5", "loud", "10000,5,-1"):
            out = os.path.join(self.tmp.name, "rec-bad")
            r = run(*base, "--noise", bad, "--out", out)
            self.assertEqual(r.returncode, 2, bad + ": " + r.stderr)
            self.assertIn("--noise", r.stderr, bad)
            self.assertFalse(os.path.exists(out), "refused before anything is recorded")
        r = run(*base, "--noise", "none", "--no-noise", "--out", os.path.join(self.tmp.name, "rec-both"))
        self.assertEqual(r.returncode, 2)
        self.assertIn("not both", r.stderr)
        for spec, gain, read in (("low-light", 2500 / 4031, 8 / (2500 / 4031)), ("30000,7,50", 30000 / 4031, 7 / (30000 / 4031)),
                                 (None, 10000 / 4031, 5 / (10000 / 4031))):
            out = os.path.join(self.tmp.name, "rec-" + (spec or "default").replace(",", "-"))
            r = run(*base, *(["--noise", spec] if spec else []), "--out", out)
            self.assertEqual(r.returncode, 0, r.stderr)
            with open(os.path.join(out, "radiometry.json")) as f:
                rm = json.load(f)
            self.assertAlmostEqual(rm["gain_e_per_dn"], gain, places=6, msg=spec)
            self.assertAlmostEqual(rm["read_noise_dn"], read, places=6, msg=spec)

    def test_stray_positionals_are_refused(self):
        self.expect_usage_error(["dome", "geodesic:2", "geodesic:4"], "unexpected argument 'geodesic:4'")
        self.expect_usage_error(["site", "to-enu", "stray", "--origin", "34,135,0"], "unexpected argument 'stray'")
        self.expect_usage_error(["board", "stray", "--out", os.path.join(self.d, "b")], "unexpected argument 'stray'")
        self.expect_usage_error(["sun", "stray", "--lat", "0", "--lon", "0", "--height", "0", "--time",
                                 "2026-01-01T00:00Z"], "unexpected argument 'stray'")


class Limits(unittest.TestCase):
    """Issue 28: resource limits as options. Each default is beyond what a real site needs; an
    input beyond one is refused (exit 1) naming the limit and the --max-* option that raises it,
    and the option does raise it. Every command takes them (docs/CONVENTIONS.md "Limits")."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.d = self.tmp.name

    def tearDown(self):
        self.tmp.cleanup()

    def expect_limit(self, args, limit, option):
        r = run(*args)
        self.assertEqual(r.returncode, 1, f"{args}: {r.stderr}")
        self.assertIn(f"resource limit {limit}; {option} raises it", r.stderr, args)
        return r

    def test_file_size(self):
        p = os.path.join(self.d, "two-mb.cameramodel")
        with open(p, "w") as f:
            f.truncate(2 << 20)  # sparse; under the camera model's own 256 MB cap
        r = run("model", "info", p)
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertNotIn("too large", r.stderr)  # read, and refused as not a model
        self.expect_limit(["model", "info", p, "--max-file-mb", "1"], "max_file_bytes", "--max-file-mb")
        self.expect_limit(["model", "info", "--max-file-mb=1", p], "max_file_bytes", "--max-file-mb")

    def test_triangles_and_texel_cells_in_a_bake(self):
        scene = os.path.join(ROOT, "fixtures", "gltf-building", "scene.json")
        out = os.path.join(self.d, "b.basis")
        bake = ["bake", "--scene", scene, "--dome", "geodesic:2", "--out", out, "--quiet"]
        r = self.expect_limit(bake + ["--max-triangles", "10"], "max_triangles", "--max-triangles")
        self.assertIn("house.glb", r.stderr)
        r = self.expect_limit(bake + ["--max-texel-cells", "1000"], "max_texel_cells", "--max-texel-cells")
        self.assertIn("texel-cells, more than 1000", r.stderr)
        self.assertFalse(os.path.exists(out))
        r = run(*bake, "--max-texel-cells", "100000000")  # 10752 texels x 42 cells fits
        self.assertEqual(r.returncode, 0, r.stderr)

    def test_knots_in_a_calibration(self):
        corners = os.path.join(ROOT, "..", "shared", "external", "mrcal-figueroa", "cam0-corners.vnl")
        if not os.path.exists(corners):
            self.skipTest("needs ../shared/external/mrcal-figueroa")
        args = ["calibrate", "--corners", corners, "--imagersize", "6016", "4016", "--object-spacing", "0.077",
                "--object-width-n", "10", "--out", os.path.join(self.d, "m.cameramodel"),
                "--lensmodel", "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=60_Ny=50_fov_x_deg=170"]
        r = self.expect_limit(args, "max_knots", "--max-knots")
        self.assertIn("60 x 50 = 3000 knots; at most 2500", r.stderr)
        r = self.expect_limit(args + ["--max-knots", "2999"], "max_knots", "--max-knots")
        self.assertIn("at most 2999", r.stderr)

    def test_frames_in_a_recording(self):
        rec = os.path.join(ROOT, "fixtures", "demo-session", "recording")
        self.assertEqual(run("recording", "check", rec).returncode, 0)
        r = self.expect_limit(["recording", "check", rec, "--max-frames", "3"], "max_frames", "--max-frames")
        self.assertIn("data.csv has more than 3 frame lines", r.stderr)

    def test_image_pixels(self):
        p = os.path.join(self.d, "im.png")
        write_png(p, 64, 64)
        self.expect_limit(["detect", "--tags", "tag36h11", p, "--max-image-pixels", "100"], "max_image_pixels",
                          "--max-image-pixels")
        self.assertEqual(run("detect", "--tags", "tag36h11", p, "--max-image-pixels", "4096").returncode, 0)

    def test_bad_limit_values_are_usage_errors(self):
        for opt, value in [("--max-knots", "0"), ("--max-knots", "2.5"), ("--max-file-mb", "-1"),
                           ("--max-frames", "0x10"), ("--max-triangles", "1e3"), ("--max-image-pixels", "10")]:
            r = run("model", "info", model("hmd1280-opencv8.cameramodel"), opt, value)
            self.assertEqual(r.returncode, 2, f"{opt} {value}: {r.stderr}")
            self.assertIn(opt, r.stderr)
        r = run("model", "info", "--max-knots")
        self.assertEqual(r.returncode, 2, r.stderr)
        self.assertIn("--max-knots needs a value", r.stderr)

    def test_help_lists_them(self):
        r = run("help")
        for opt in ("--max-file-mb", "--max-image-pixels", "--max-triangles", "--max-texel-cells", "--max-knots",
                    "--max-frames"):
            self.assertIn(opt, r.stdout)


class Dome(unittest.TestCase):
    def test_json(self):
        r = run("dome", "geodesic:8", "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout)
        self.assertEqual(len(j["cells"]), 341)
        total = math.fsum(c["solid_angle_sr"] for c in j["cells"])
        self.assertAlmostEqual(total, 2 * math.pi, delta=1e-12)
        for c in j["cells"]:
            self.assertEqual(len(c["dir_enu"]), 3)
            self.assertGreaterEqual(c["dir_enu"][2], 0)
            self.assertGreater(c["solid_angle_sr"], 0)

    def test_polygons_and_svg(self):
        with tempfile.TemporaryDirectory() as d:
            svg = os.path.join(d, "dome.svg")
            r = run("dome", "geodesic:3", "--json", "--polygons", "--svg", svg)
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertIn("polygon_enu", json.loads(r.stdout)["cells"][0])
            with open(svg) as f:
                self.assertIn("<polygon", f.read())

    def test_bad_spec(self):
        for spec in ("geodesic:0", "geodesic:99", "tregenza:145"):
            r = run("dome", spec)
            self.assertEqual(r.returncode, 1, spec)
            self.assertIn(spec.split(":")[0], r.stderr)


class Site(unittest.TestCase):
    def test_round_trip(self):
        origin = "34.47,135.81,140"
        r = run("site", "to-enu", "--origin", origin, stdin="34.471 135.812 150\n")
        self.assertEqual(r.returncode, 0, r.stderr)
        e = r.stdout.split()
        self.assertGreater(float(e[0]), 0)  # east
        self.assertGreater(float(e[1]), 0)  # north
        r = run("site", "to-geodetic", "--origin", origin, stdin=" ".join(e) + "\n")
        lat, lon, h = map(float, r.stdout.split())
        self.assertAlmostEqual(lat, 34.471, places=9)
        self.assertAlmostEqual(lon, 135.812, places=9)
        self.assertAlmostEqual(h, 150, places=5)

    def test_orthometric_without_geoid(self):
        if os.path.exists("/usr/share/GeographicLib/geoids/egm96-5.pgm"):
            self.skipTest("a geoid dataset is installed here")
        r = run("site", "to-enu", "--origin", "34.47,135.81,140", "--orthometric", stdin="34.47 135.81 140\n")
        self.assertEqual(r.returncode, 1)
        self.assertIn("geoid", r.stderr)


class Luminance(unittest.TestCase):
    """Simulated bracket with exact truth -> skyshade luminance, through the CLI contracts."""

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.sky = os.path.join(cls.tmp.name, "sky")
        r = run("sky", "simulate", "--model", model("fisheye200-splined.cameramodel"), "--cie-type", "12",
                "--sun-azimuth-deg", "135", "--sun-elevation-deg", "40", "--dome", "geodesic:6",
                # x20 apart; scale 1 cd/m^2 per DN/s keeps the disc (~1.5e9 cd/m^2) at ~2900 DN at 2 us.
                "--exposures-us", "2,40,800,16000,320000", "--scale", "1", "--out", cls.sky)
        cls.simulate = r
        # The contracts that do not depend on the lens's resolution (warnings, refusals, the
        # luxmeter fit, the sun against SPA) run on a 768 px all-sky camera: ~4x cheaper to
        # simulate and measure than the 2048 px fisheye, which keeps the accuracy goals' cases.
        cls.small = os.path.join(cls.tmp.name, "small")
        cls.simulate_small = run("sky", "simulate", "--model", model(SMALL), "--cie-type", "12", "--sun-azimuth-deg", "135",
                                 "--sun-elevation-deg", "40", "--dome", "geodesic:4", "--exposures-us", "2,40,800,16000,320000",
                                 "--scale", "1", "--out", cls.small)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_simulate_records_the_sensor_noise(self):
        """The default --noise realistic: 10 000 e- over 4031 DN, 5 e- read, 20 e-/s dark."""
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        with open(os.path.join(self.sky, "radiometry.json")) as f:
            rm = json.load(f)
        self.assertAlmostEqual(rm["gain_e_per_dn"], 10000 / 4031, places=9)
        self.assertAlmostEqual(rm["read_noise_dn"], 5 / (10000 / 4031), places=9)
        with open(os.path.join(self.sky, "truth.json")) as f:
            camera = json.load(f)["camera"]
        self.assertAlmostEqual(camera["full_well_e"], 10000, places=6)
        self.assertEqual(camera["dark_current_e_per_s"], 20)
        self.assertIn("10000 e- full well", self.simulate.stdout)

    def test_footprint_means_at_stride_4(self):
        """--sampling points --footprint-means at stride 4: recorded in the JSON, and on the goals against the truth."""
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        out = os.path.join(self.tmp.name, "footprint.json")
        base = ["luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(self.sky, "bracket.csv"), "--radiometry", os.path.join(self.sky, "radiometry.json"),
                "--dome", "geodesic:6", "--stride", "4", "--json", out, "--truth", os.path.join(self.sky, "truth.json"),
                "--quiet"]
        r = run(*base, "--sampling", "points", "--footprint-means")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            j = json.load(f)
        self.assertTrue(j["table"]["footprint_means"])
        self.assertEqual(j["table"]["sampling"], "points")
        self.assertEqual(j["table"]["stride_px"], 4)
        e = j["errors_vs_truth"]
        self.assertLess(e["S_rms"], 1e-3, e)
        # Block sampling (the default) already uses every pixel: --footprint-means goes with points.
        r = run(*base, "--footprint-means")
        self.assertNotEqual(r.returncode, 0)
        self.assertIn("--sampling points", r.stderr)
        r = run(*base, "--sampling", "pixels")
        self.assertNotEqual(r.returncode, 0)
        self.assertIn("pixels", r.stderr)

    def test_blocks_by_default_at_stride_4(self):
        """The default sampling: block means at stride 4, every pixel's light, on the goals against the truth."""
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        out = os.path.join(self.tmp.name, "blocks.json")
        r = run("luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(self.sky, "bracket.csv"), "--radiometry", os.path.join(self.sky, "radiometry.json"),
                "--dome", "geodesic:6", "--stride", "4", "--json", out, "--truth", os.path.join(self.sky, "truth.json"),
                "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            j = json.load(f)
        self.assertEqual(j["table"]["sampling"], "blocks")
        self.assertFalse(j["table"]["footprint_means"])
        e = j["errors_vs_truth"]
        self.assertLess(e["S_rms"], 1e-3, e)
        self.assertLess(e["S_worst"], 5e-3, e)
        self.assertLess(abs(e["sun_illuminance"]), 0.02, e)
        self.assertLess(abs(e["horizontal_illuminance"]), 5e-3, e)

    def test_noise_specs(self):
        out = os.path.join(self.tmp.name, "noise")
        base = ["sky", "simulate", "--model", model("allsky768-stereographic.cameramodel"), "--dome", "geodesic:2",
                "--exposures-us", "100,1000", "--out", out]
        for bad in ("10000,5", "loud", "0,5,20", "10000,5,nan"):
            r = run(*base, "--noise", bad)
            self.assertNotEqual(r.returncode, 0, bad)
            self.assertIn("--noise", r.stderr, bad)
            self.assertTrue(bad in r.stderr or "SensorNoise" in r.stderr, r.stderr)
        r = run(*base, "--noise", "none", "--no-noise")
        self.assertNotEqual(r.returncode, 0)
        self.assertIn("not both", r.stderr)
        r = run(*base, "--noise", "30000,7,50")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(os.path.join(out, "truth.json")) as f:
            camera = json.load(f)["camera"]
        self.assertAlmostEqual(camera["full_well_e"], 30000, places=6)
        self.assertEqual(camera["dark_current_e_per_s"], 50)

    def test_simulate_writes_a_bracket_and_truth(self):
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        for name in ("bracket.csv", "radiometry.json", "truth.json"):
            self.assertTrue(os.path.exists(os.path.join(self.sky, name)), name)
        with open(os.path.join(self.sky, "bracket.csv")) as f:
            self.assertEqual(f.readline().strip().split(",")[:2], ["path", "exposure_s"])

    def test_luminance_contract_and_accuracy(self):
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        out = os.path.join(self.tmp.name, "sky.json")
        svg = os.path.join(self.tmp.name, "S.svg")
        r = run("luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(self.sky, "bracket.csv"), "--radiometry",
                os.path.join(self.sky, "radiometry.json"), "--dome", "geodesic:6", "--json", out, "--svg", svg,
                "--truth", os.path.join(self.sky, "truth.json"), "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            j = json.load(f)
        for key in ("cells", "S", "S_rgb", "sun", "sh9", "timings_ms"):
            self.assertIn(key, j)
        self.assertEqual(len(j["cells"]), 196)
        self.assertEqual(len(j["S"]), 196)
        self.assertEqual(len(j["sh9"]), 9)
        for key in ("dir_enu", "illuminance", "clipped"):
            self.assertIn(key, j["sun"])
        self.assertTrue(j["sun"]["visible"])
        self.assertTrue(all(math.isfinite(x) for x in j["S"]))
        self.assertEqual(j["warnings"], [], "a well exposed bracket with its radiometry: nothing to warn about")
        e = j["errors_vs_truth"]
        # The issue's accuracy goals (cells above 5 deg).
        self.assertLess(e["S_rms"], 1e-3)
        self.assertLess(e["S_worst"], 5e-3)
        self.assertLess(e["sun_direction_deg"], 0.05)
        self.assertLess(abs(e["sun_illuminance"]), 0.02)
        self.assertLess(abs(e["horizontal_illuminance"]), 5e-3)
        with open(svg) as f:
            self.assertIn("<polygon", f.read())

    def test_clipped_sun_is_found_and_flagged(self):
        sky = os.path.join(self.tmp.name, "clipped")
        r = run("sky", "simulate", "--model", model(SMALL), "--sun-azimuth-deg", "200",
                "--sun-elevation-deg", "50", "--dome", "geodesic:4", "--out", sky)  # default exposures: clipped
        self.assertEqual(r.returncode, 0, r.stderr)
        out = os.path.join(self.tmp.name, "clipped.json")
        r = run("luminance", "--model", model(SMALL), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(sky, "bracket.csv"), "--radiometry", os.path.join(sky, "radiometry.json"),
                "--dome", "geodesic:4", "--json", out, "--truth", os.path.join(sky, "truth.json"), "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            j = json.load(f)
        self.assertTrue(j["sun"]["visible"])
        self.assertTrue(j["sun"]["clipped"])
        self.assertTrue(j["sun"]["estimated"])
        self.assertLess(j["errors_vs_truth"]["sun_direction_deg"], 0.1)
        self.assertLess(j["errors_vs_truth"]["S_rms"], 5e-3, "the clipped disc is taken out of the cells")

    def test_bayer_mosaic_meets_the_goals(self):
        # A raw RGGB bracket (one channel per pixel), measured on 2x2 superpixels without demosaic.
        sky = os.path.join(self.tmp.name, "bayer")
        r = run("sky", "simulate", "--model", model("fisheye200-splined.cameramodel"), "--cie-type", "7",
                "--sun-azimuth-deg", "320", "--sun-elevation-deg", "47", "--dome", "geodesic:6", "--bayer",
                "--exposures-us", "2,40,800,16000,320000", "--scale", "1", "--out", sky)
        self.assertEqual(r.returncode, 0, r.stderr)
        out = os.path.join(self.tmp.name, "bayer.json")
        base = ["luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(sky, "bracket.csv"), "--radiometry", os.path.join(sky, "radiometry.json"),
                "--dome", "geodesic:6", "--json", out, "--truth", os.path.join(sky, "truth.json"), "--quiet"]
        r = run(*base, "--cfa", "RGGB")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            e = json.load(f)["errors_vs_truth"]
        self.assertLess(e["S_rms"], 1e-3)
        self.assertLess(e["S_worst"], 5e-3)
        self.assertLess(e["sun_direction_deg"], 0.05)
        self.assertLess(abs(e["sun_illuminance"]), 0.02)
        self.assertLess(abs(e["horizontal_illuminance"]), 5e-3)
        with open(os.path.join(sky, "radiometry.json")) as f:
            self.assertEqual(json.load(f)["cfa"], "RGGB", "the simulator records its mosaic")
        r = run(*base)  # without --cfa: the radiometric model's
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            self.assertEqual(json.load(f)["errors_vs_truth"]["S_rms"], e["S_rms"])
        r = run(*base, "--cfa", "RGBG")
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("RGBG", r.stderr)

    def test_sun_is_compared_with_spa(self):
        # Asuka, Nara at 10:00 JST on the solstice: the simulator puts the sun where SPA says, the
        # luminance command measures it and reports the angle to SPA's direction.
        sky = os.path.join(self.tmp.name, "asuka")
        place = ["--lat", "34.47", "--lon", "135.81", "--time", "2026-06-21T10:00:00+09:00"]
        r = run("sky", "simulate", "--model", model(SMALL), *place, "--dome", "geodesic:4",
                "--exposures-us", "2,40,800,16000,320000", "--scale", "1", "--out", sky)
        self.assertEqual(r.returncode, 0, r.stderr)
        out = os.path.join(self.tmp.name, "asuka.json")
        r = run("luminance", "--model", model(SMALL), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(sky, "bracket.csv"), "--radiometry", os.path.join(sky, "radiometry.json"),
                "--dome", "geodesic:4", "--json", out, *place, "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            spa = json.load(f)["sun"]["spa"]
        self.assertAlmostEqual(spa["azimuth_deg"], 105.236, delta=0.01)
        self.assertLess(spa["angle_to_measured_deg"], 0.05)
        r = run("luminance", "--model", model(SMALL), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(sky, "bracket.csv"), "--dome", "geodesic:4", "--json", out,
                "--lat", "34.47", "--quiet")
        self.assertEqual(r.returncode, 2, "--lat without --lon/--time is a usage error")

    def test_refusals(self):
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        base = ["luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(self.sky, "bracket.csv"), "--dome", "geodesic:6", "--json",
                os.path.join(self.tmp.name, "x.json")]
        r = run(*base[:4], "2,0,0,0,1,0,0,0,1", *base[5:], "--quiet")
        self.assertEqual(r.returncode, 1)
        self.assertIn("rotation", r.stderr)
        r = run(*base[:6], os.path.join(self.tmp.name, "missing.csv"), *base[7:], "--quiet")
        self.assertEqual(r.returncode, 1)
        r = run(*base[:8], "geodesic:99", *base[9:], "--quiet")
        self.assertEqual(r.returncode, 1)
        r = run(*base, "--radiometry", os.path.join(self.sky, "radiometry.json"), "--black-level", "3")
        self.assertEqual(r.returncode, 2)
        # A model whose imager does not match the frames.
        r = run("luminance", "--model", model("figueroa-opencv8.cameramodel"), *base[3:], "--quiet")
        self.assertEqual(r.returncode, 1)
        self.assertIn("imager", r.stderr)

    def luminance_args(self, sky, out, dome="geodesic:6", lens="fisheye200-splined.cameramodel"):
        return ["luminance", "--model", model(lens), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(sky, "bracket.csv"), "--dome", dome, "--json", out, "--quiet"]

    def test_issue28_absurd_radiometry_is_refused(self):
        # scale 1e308 wrote S_rgb: null and a NaN horizontal illuminance with exit 0.
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        with open(os.path.join(self.sky, "radiometry.json")) as f:
            good = json.load(f)
        out = os.path.join(self.tmp.name, "absurd.json")
        for field, value in (("scale", 1e308), ("scale", 1e-300), ("nd_transmittance", 1e-300),
                             ("gain_e_per_dn", 1e300), ("camera_to_rgb", [[1e20, 0, 0], [0, 1, 0], [0, 0, 1]])):
            bad = dict(good)
            bad[field] = value
            path = os.path.join(self.tmp.name, "absurd-%s.json" % field)
            with open(path, "w") as f:
                json.dump(bad, f)
            r = run(*self.luminance_args(self.sky, out), "--radiometry", path)
            self.assertEqual(r.returncode, 1, "%s = %r: %s" % (field, value, r.stderr))
            self.assertIn(path, r.stderr)
            self.assertIn(field, r.stderr)
            self.assertIn("plausible range", r.stderr)
        self.assertFalse(os.path.exists(out))

    def test_issue25_luxmeter_sets_the_scale_and_refuses_a_wrong_reading(self):
        """radiometry calibrate --luxmeter: the true illuminance keeps the simulator's scale within 1 %;
        a reading 10x off (klux typed as lux) is refused with exit 1, naming both values, and writes nothing."""
        self.assertEqual(self.simulate_small.returncode, 0, self.simulate_small.stderr)
        with open(os.path.join(self.small, "truth.json")) as f:
            lux = json.load(f)["horizontal_illuminance_lux"]
        args = ["radiometry", "calibrate", "--radiometry", os.path.join(self.small, "radiometry.json"),
                "--bracket", os.path.join(self.small, "bracket.csv"), "--model", model(SMALL),
                "--R-enu-cam", "1,0,0,0,1,0,0,0,1", "--dome", "geodesic:4"]
        out = os.path.join(self.tmp.name, "lux.json")
        r = run(*args, "--luxmeter", repr(lux), "--out", out, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout)
        self.assertEqual(j["fit"], "luxmeter")
        self.assertAlmostEqual(j["scale"], 1.0, delta=0.01)
        self.assertTrue(j["sun_visible"])
        with open(out) as f:
            self.assertAlmostEqual(json.load(f)["scale"], j["scale"], places=12)
        wrong = os.path.join(self.tmp.name, "lux-wrong.json")
        r = run(*args, "--luxmeter", "%.1f" % (lux / 10), "--out", wrong)
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("disagrees with the frames'", r.stderr)
        self.assertIn("at most 3", r.stderr)
        self.assertFalse(os.path.exists(wrong))
        # A fit option with a response-calibration option: a usage error (exit 2).
        r = run(*args, "--luxmeter", "1000", "--knots", "8", "--out", wrong)
        self.assertEqual(r.returncode, 2, r.stderr)
        self.assertIn("--knots is for the response calibration", r.stderr)

    def test_issue28_all_saturated_bracket_warns(self):
        # Every exposure saturated everywhere: 6.3e9 lux, no word. Now a warning, stderr and JSON.
        sky = os.path.join(self.tmp.name, "saturated")
        r = run("sky", "simulate", "--model", model(SMALL), "--sun-azimuth-deg", "135",
                "--sun-elevation-deg", "40", "--dome", "geodesic:4", "--exposures-us", "10000,20000", "--scale", "0.001",
                "--out", sky)
        self.assertEqual(r.returncode, 0, r.stderr)
        out = os.path.join(self.tmp.name, "saturated.json")
        r = run(*self.luminance_args(sky, out, "geodesic:4", SMALL), "--radiometry", os.path.join(sky, "radiometry.json"))
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("warning: every exposure is saturated at", r.stderr)
        with open(out) as f:
            j = json.load(f)
        self.assertEqual(len(j["warnings"]), 1, j["warnings"])
        self.assertIn("every exposure is saturated at", j["warnings"][0])
        self.assertIn("lower bounds", j["warnings"][0])
        self.assertGreater(j["sky_samples"]["clipped"], 0.99 * j["sky_samples"]["merged"])

    def test_issue28_black_level_without_saturation_warns(self):
        # --black-level alone kept saturation at 65535 for 12-bit frames: the clipped sun went from
        # ~80,000 lux to ~1,000 without a word.
        self.assertEqual(self.simulate_small.returncode, 0, self.simulate_small.stderr)
        out = os.path.join(self.tmp.name, "black.json")
        r = run(*self.luminance_args(self.small, out, "geodesic:4", SMALL), "--black-level", "64")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("warning: --black-level without --saturation", r.stderr)
        with open(out) as f:
            w = json.load(f)["warnings"]
        self.assertTrue(any("--black-level without --saturation" in x for x in w), w)
        self.assertTrue(any("the largest is 4095 DN" in x and "--saturation 4095" in x for x in w), w)
        # Given both, nothing to say about the saturation.
        r = run(*self.luminance_args(self.small, out, "geodesic:4", SMALL), "--black-level", "64", "--saturation", "4095")
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            self.assertEqual(json.load(f)["warnings"], [])


def read_skyvec(path):
    """A Radiance sky vector as genskyvec writes it: the header's keys, then the rows."""
    with open(path) as f:
        text = f.read()
    header, data = text.split("\n\n", 1)
    lines = header.split("\n")
    keys = dict(l.split("=", 1) for l in lines[1:] if "=" in l)
    rows = [[float(x) for x in l.split()] for l in data.strip("\n").split("\n")]
    return lines, keys, rows, text


def radiance_patches(mf):
    """Radiance's sky patches (genskyvec.pl's rhcal): per bin 1.., its solid angle and centre."""
    alpha = math.radians(90 / (7 * mf + 0.5))
    out = []
    for r in range(7 * mf):
        n = mf * [30, 30, 24, 24, 18, 12, 6][r // mf]
        for c in range(n):
            omega = 2 * math.pi / n * (math.sin(alpha * (r + 1)) - math.sin(alpha * r))
            out.append((omega, (r + 0.5) * alpha, c * 2 * math.pi / n))
    out.append((2 * math.pi * (1 - math.cos(alpha / 2)), math.pi / 2, 0))
    return out


def radiance_luminance(rgb):
    """Radiance's luminance of its RGB radiance (color.h's coefficients, 179 lm/W)."""
    return 179 * (0.265074126 * rgb[0] + 0.670114631 * rgb[1] + 0.064811243 * rgb[2])


class FieldFits(unittest.TestCase):
    """sky target's calibration targets with truth through radiometry calibrate's field fits."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()

    def tearDown(self):
        self.tmp.cleanup()

    def test_issue25_field_fits_and_their_refusals(self):
        """sky target -> radiometry calibrate --flat-field / --chart / --nd-with: each updates the model;
        too few views, a chart off the image and swapped ND brackets are refused with exit 1 and a named cause."""
        cal = os.path.join(self.tmp.name, "cal")
        r = run("sky", "target", "--out", cal, "--size", "192,144", "--gradient", "0.001,0")
        self.assertEqual(r.returncode, 0, r.stderr)
        model_path = os.path.join(cal, "model.json")
        base = ["radiometry", "calibrate", "--radiometry", os.path.join(cal, "radiometry.json"), "--out", model_path]
        r = run(*base, "--flat-field", os.path.join(cal, "flat"), "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout)
        self.assertEqual(j["views"], 4)
        self.assertAlmostEqual(1 + j["coefficients"][0] + j["coefficients"][1] + j["coefficients"][2], 0.71, delta=0.005)
        two = ",".join(os.path.join(cal, "flat", "view_%02d" % k, "bracket.csv") for k in (0, 1))
        r = run(*base, "--flat-field", two)
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("2 view(s), at least 3", r.stderr)
        update = ["radiometry", "calibrate", "--radiometry", model_path, "--out", model_path]
        r = run(*update, "--chart", os.path.join(cal, "chart.json"), "--bracket", os.path.join(cal, "chart", "bracket.csv"), "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertLess(json.loads(r.stdout)["rms_delta_e"], 1.0)
        with open(os.path.join(cal, "chart.json")) as f:
            chart = json.load(f)
        for c in chart["grid"]["corners_px"]:
            c[0] += 100
        off = os.path.join(cal, "chart-off.json")
        with open(off, "w") as f:
            json.dump(chart, f)
        r = run(*update, "--chart", off, "--bracket", os.path.join(cal, "chart", "bracket.csv"))
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("chart not found", r.stderr)
        nd = [os.path.join(cal, "nd", d, "bracket.csv") for d in ("with", "without")]
        r = run(*update, "--nd-with", nd[1], "--nd-without", nd[0])
        self.assertEqual(r.returncode, 1, r.stderr)
        self.assertIn("swapped", r.stderr)
        r = run(*update, "--nd-with", nd[0], "--nd-without", nd[1], "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertAlmostEqual(json.loads(r.stdout)["transmittance"][0], 0.0104, delta=0.0001)
        with open(model_path) as f:
            m = json.load(f)
        self.assertEqual(len(m["vignetting"]["coefficients"]), 3)
        self.assertAlmostEqual(m["nd_colour"][2] / m["nd_colour"][1], 0.93, delta=0.005)

    def test_issue25_per_channel_vignetting(self):
        """A lens whose red falls off faster than its blue (sky target --vignetting-r/g/b): the flat-field
        fit stores each channel's falloff, within 0.5 % of the truth at the edge; --one-falloff stores the
        channels' mean only; --vignetting-r alone is refused."""
        cal = os.path.join(self.tmp.name, "cal-rgb")
        truth = {"r": [-0.42, 0.08], "g": [-0.35, 0.06], "b": [-0.29, 0.04]}
        colour = [x for c in "rgb" for x in ("--vignetting-" + c, ",".join(str(a) for a in truth[c]))]
        r = run("sky", "target", "--out", cal, "--size", "192,144", "--vignetting-r", "-0.42,0.08")
        self.assertEqual(r.returncode, 2, r.stderr)
        self.assertIn("go together", r.stderr)
        r = run("sky", "target", "--out", cal, "--size", "192,144", *colour)
        self.assertEqual(r.returncode, 0, r.stderr)
        model_path = os.path.join(cal, "model.json")
        base = ["radiometry", "calibrate", "--radiometry", os.path.join(cal, "radiometry.json"), "--out", model_path,
                "--flat-field", os.path.join(cal, "flat")]
        r = run(*base, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout)
        self.assertTrue(j["stored_per_channel"])
        self.assertGreater(j["channel_deviation"][0], 0.02, j)
        with open(model_path) as f:
            v = json.load(f)["vignetting"]
        def at(coefficients, r):
            return 1 + sum(a * r ** (2 * (k + 1)) for k, a in enumerate(coefficients))
        for c, name in enumerate("rgb"):
            # The fit's radius is the farthest lit pixel: the corner, as the truth's.
            self.assertAlmostEqual(at(v["channel_coefficients"][c], 1.0) / at(truth[name], 1.0), 1.0, delta=0.005, msg=name)
        r = run(*base, "--one-falloff")
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assertIn("the common falloff for every channel (--one-falloff)", r.stdout)
        with open(model_path) as f:
            self.assertNotIn("channel_coefficients", json.load(f)["vignetting"])


class Radiance(unittest.TestCase):
    """skyshade luminance --dome tregenza --radiance-skyvec on a simulated bracket with exact truth."""

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.sky = os.path.join(cls.tmp.name, "sky")
        cls.simulate = run("sky", "simulate", "--model", model("fisheye200-splined.cameramodel"), "--cie-type", "12",
                           "--sun-azimuth-deg", "135", "--sun-elevation-deg", "40", "--dome", "tregenza",
                           "--exposures-us", "2,40,800,16000,320000", "--scale", "1", "--out", cls.sky)
        with open(os.path.join(cls.sky, "truth.json")) as f:
            cls.truth = json.load(f)

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def luminance(self, *extra):
        return run("luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                   "--bracket", os.path.join(self.sky, "bracket.csv"), "--radiometry",
                   os.path.join(self.sky, "radiometry.json"), "--dome", "tregenza", "--quiet", *extra)

    def test_sky_vector_against_the_truth(self):
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        vec, sun, js = (os.path.join(self.tmp.name, n) for n in ("sky.skyvec", "sun.rad", "sky.json"))
        r = self.luminance("--radiance-skyvec", vec, "--radiance-sun", sun, "--json", js)
        self.assertEqual(r.returncode, 0, r.stderr)
        lines, keys, rows, text = read_skyvec(vec)
        self.assertEqual(lines[0], "#?RADIANCE")
        for k, v in (("NROWS", "146"), ("NCOLS", "1"), ("NCOMP", "3"), ("FORMAT", "ascii"),
                     ("SKYSHADE_DOME", "tregenza"), ("SKYSHADE_SUN", "separate")):
            self.assertEqual(keys.get(k), v, k)
        self.assertEqual(len(rows), 146)
        self.assertTrue(all(len(row) == 3 and all(math.isfinite(x) and x >= 0 for x in row) for row in rows))
        self.assertTrue(text.endswith("\n"))
        # Patch i + 1 is truth cell i: its mean radiance x Radiance's solid angle, Radiance's luminance.
        patches = radiance_patches(1)
        rel = [radiance_luminance(rows[i + 1]) * patches[i][0] / self.truth["S"][i] - 1 for i in range(145)]
        above = rel[30:]  # the rows above the horizon row
        self.assertLess(math.sqrt(sum(x * x for x in above) / len(above)), 1e-3)
        self.assertLess(max(abs(x) for x in above), 5e-3)
        # The horizon row: pixels straddling the horizon mix the (black) simulated ground in.
        self.assertLess(max(abs(x) for x in rel[:30]), 1.5e-2)
        # The sun apart: its direction, and radiance x solid angle = its direct normal illuminance.
        d = [float(x) for x in keys["SKYSHADE_SUN_DIRECTION"].split()]
        t = self.truth["sun"]["dir_enu"]
        self.assertLess(math.degrees(math.acos(min(1, sum(a * b for a, b in zip(d, t))))), 0.05)
        e_sun = radiance_luminance([float(x) for x in keys["SKYSHADE_SUN_RADIANCE"].split()]) * float(keys["SKYSHADE_SUN_SOLID_ANGLE_SR"])
        self.assertLess(abs(e_sun / self.truth["sun"]["illuminance"] - 1), 0.02)
        with open(js) as f:
            h = json.load(f)["horizontal_illuminance_lux"]
        self.assertLess(abs(radiance_luminance(rows[0]) / (0.2 * h / math.pi) - 1), 1e-3, "the ground: 0.2 E_h / pi")
        with open(sun) as f:
            rad = f.read()
        self.assertIn("void light solar", rad)
        self.assertIn("solar source sun", rad)

    def test_sun_in_the_patches_as_genskyvec(self):
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        apart, inside = (os.path.join(self.tmp.name, n) for n in ("apart.skyvec", "inside.skyvec"))
        self.assertEqual(self.luminance("--radiance-skyvec", apart).returncode, 0)
        r = self.luminance("--radiance-skyvec", inside, "--radiance-sun-in-patches", "--ground-reflectance", "0")
        self.assertEqual(r.returncode, 0, r.stderr)
        _, k_apart, r_apart, _ = read_skyvec(apart)
        _, k_in, r_in, _ = read_skyvec(inside)
        self.assertEqual(k_in["SKYSHADE_SUN"], "in-patches")
        self.assertNotIn("SKYSHADE_SUN_RADIANCE", k_in)
        self.assertEqual(r_in[0], [0.0, 0.0, 0.0], "--ground-reflectance 0")
        patches = radiance_patches(1)
        added = [(radiance_luminance(r_in[i + 1]) - radiance_luminance(r_apart[i + 1])) * patches[i][0] for i in range(145)]
        self.assertEqual(sum(1 for a in added if a > 1e-3), 3, "genskyvec shares the sun among 3 patches")
        e_sun = radiance_luminance([float(x) for x in k_apart["SKYSHADE_SUN_RADIANCE"].split()]) * float(k_apart["SKYSHADE_SUN_SOLID_ANGLE_SR"])
        self.assertLess(abs(sum(added) / e_sun - 1), 1e-6)

    def test_refusals(self):
        self.assertEqual(self.simulate.returncode, 0, self.simulate.stderr)
        out = os.path.join(self.tmp.name, "x.skyvec")
        r = run("luminance", "--model", model("fisheye200-splined.cameramodel"), "--R-enu-cam", "1,0,0,0,1,0,0,0,1",
                "--bracket", os.path.join(self.sky, "bracket.csv"), "--dome", "geodesic:6", "--radiance-skyvec", out)
        self.assertEqual(r.returncode, 2)
        self.assertIn("tregenza", r.stderr)
        r = self.luminance("--radiance-skyvec", out, "--radiance-sun", out + ".rad", "--radiance-sun-in-patches")
        self.assertEqual(r.returncode, 2)
        r = self.luminance("--json", out + ".json", "--radiance-sun", out + ".rad")
        self.assertEqual(r.returncode, 2)
        self.assertIn("--radiance-skyvec", r.stderr)
        for bad in ("-0.1", "1.5", "nan"):
            r = self.luminance("--radiance-skyvec", out, "--ground-reflectance", bad)
            self.assertNotEqual(r.returncode, 0, bad)
            self.assertIn("reflectance", r.stderr, bad)
        self.assertFalse(os.path.exists(out), "nothing written on a refusal")


class Demo(unittest.TestCase):
    def test_writes_report_deterministically(self):
        outputs = []
        with tempfile.TemporaryDirectory() as d:
            for k in range(2):
                out = os.path.join(d, f"run{k}")
                r = run("demo", "--model", model("fisheye200-splined.cameramodel"), "--out", out, "--json")
                self.assertEqual(r.returncode, 0, r.stderr)
                summary = json.loads(r.stdout.strip().splitlines()[-1])
                self.assertGreater(summary["samples_in_view"], 0)
                with open(os.path.join(out, "sun_track.json")) as f:
                    j = json.load(f)
                j.pop("wall_s")
                outputs.append(j)
                self.assertTrue(os.path.getsize(os.path.join(out, "sky_camera.svg")) > 1000)
        self.assertEqual(outputs[0], outputs[1])
        # June solstice at Asuka: noon elevation 90 - 34.47 + 23.44.
        self.assertAlmostEqual(outputs[0]["max_elevation_deg"], 78.97, delta=0.3)


if __name__ == "__main__":
    SKYSHADE, ROOT = sys.argv[1], sys.argv[2]
    if sys.argv[3:4] == ["--expect-classes"]:
        # CTest runs one entry per class (they run in parallel); this entry fails when a class
        # is added here but not to tests/CMakeLists.txt's list, so none is left unrun.
        have = sorted(n for n, c in list(globals().items()) if isinstance(c, type) and issubclass(c, unittest.TestCase))
        want = sorted(sys.argv[4:])
        if have != want:
            sys.exit(f"cli_contract_test.py has classes {have}, tests/CMakeLists.txt runs {want}")
        sys.exit(0)
    unittest.main(argv=[sys.argv[0], "-v"] + sys.argv[3:])  # optional: the classes to run
