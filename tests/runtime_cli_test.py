#!/usr/bin/python3
"""CLI contracts of the runtime: bake -> relight -> render, checked from outside.

usage: runtime_cli_test.py SKYSHADE
"""
import json
import math
import os
import struct
import subprocess
import sys
import tempfile
import unittest
import zlib

SKYSHADE = None


def run(*args):
    env = dict(os.environ)
    if args and args[0] == "render" and "ASAN_OPTIONS" in env:
        # Mesa llvmpipe's JIT keeps 2 x 56 bytes from code LSan cannot name ("<unknown module>",
        # never a skyshade frame; test_compositor shows the same): not a leak of ours to fail on.
        env["ASAN_OPTIONS"] += ":detect_leaks=0"
    return subprocess.run([SKYSHADE, *args], capture_output=True, text=True, timeout=300, env=env)


def write_png(path, w, h, pixel):
    raw = b"".join(b"\x00" + b"".join(bytes(pixel(x, y)) for x in range(w)) for y in range(h))
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def fnv1a64(data):
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def rewrite_basis_meta(src, dst, edit):
    """Copies a basis store with its META JSON changed by edit(meta), every offset, size and
    checksum recomputed: a well-formed store whose content is hostile. Planes edit() appends get
    copies of plane 0's sections."""
    with open(src, "rb") as f:
        data = f.read()
    count = struct.unpack_from("<I", data, 12)[0]
    sections = []
    for k in range(count):
        tag, index, offset, size, checksum = struct.unpack_from("<4sIQQQ", data, 32 + 32 * k)
        body = data[offset:offset + size]
        if tag == b"META":
            meta = json.loads(body)
            planes_before = len(meta["planes"])
            edit(meta)
            body = json.dumps(meta).encode()
            checksum = fnv1a64(body)
        sections.append([tag, index, body, checksum])
    for j in range(planes_before, len(meta["planes"])):
        sections += [[tag, j, body, checksum] for tag, index, body, checksum in list(sections)
                     if index == 0 and tag in (b"CWGT", b"TDIR", b"TDAT")]
    count = len(sections)
    pad = lambda n: (n + 63) // 64 * 64
    offset = pad(32 + 32 * count)
    table, blob = b"", b""
    for tag, index, body, checksum in sections:
        table += struct.pack("<4sIQQQ", tag, index, offset + len(blob), len(body), checksum)
        blob += body + b"\0" * (pad(len(body)) - len(body))
    header_and_table = b"SKYSHBAS" + struct.pack("<IIQQ", struct.unpack_from("<I", data, 8)[0], count,
                                                  offset + len(blob), fnv1a64(table)) + table
    with open(dst, "wb") as f:
        f.write(header_and_table + b"\0" * (offset - len(header_and_table)) + blob)


class RuntimeCli(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        d = cls.dir = cls.tmp.name
        with open(os.path.join(d, "scene.json"), "w") as f:
            json.dump({"format": "skyshade-scene", "format_version": 1, "model": "procedural:pagoda",
                       "T_enu_model": {"rotation_rt": [0, 0, 0.2], "translation_m": [0, 20, 0], "scale": 0.4},
                       "planes": [{"name": "ground", "origin_enu": [-8, 12, 0], "u_axis": [1, 0, 0],
                                   "v_axis": [0, 1, 0], "size_m": [16, 16], "texel_m": 0.25}]}, f)
        r = run("dome", "geodesic:2", "--json")
        assert r.returncode == 0, r.stderr
        n = json.loads(r.stdout.splitlines()[-1])["n_cells"]
        el, az = math.radians(40), math.radians(200)
        sun = [math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)]
        with open(os.path.join(d, "sky.json"), "w") as f:
            json.dump({"format": "skyshade-sky", "format_version": 1, "dome": "geodesic:2",
                       "S_rgb": [[300.0, 350.0, 420.0]] * n, "S": [350.0] * n,
                       "sun": {"visible": True, "dir_enu": sun, "illuminance": 80000, "clipped": False}}, f)
        with open(os.path.join(d, "hmd.cameramodel"), "w") as f:
            f.write("{'lensmodel': 'LENSMODEL_OPENCV8', 'intrinsics': [200, 205, 161.1, 118.4, -0.2, 0.05, 0, 0, 0,"
                    " 0, 0, 0], 'imagersize': [320, 240], 'extrinsics': [0, 0, 0, 0, 0, 0]}\n")
        write_png(os.path.join(d, "bg.png"), 320, 240, lambda x, y: (180, 160, 140) if y < 100 else (90, 100, 110))
        a = math.radians(8)
        R = [[1, 0, 0], [0, -math.sin(a), -math.cos(a)], [0, math.cos(a), -math.sin(a)]]
        C = [0, 2, 1.7]
        t = [-sum(R[i][k] * C[k] for k in range(3)) for i in range(3)]
        cls.T = [R[0] + [t[0]], R[1] + [t[1]], R[2] + [t[2]], [0, 0, 0, 1]]
        with open(os.path.join(d, "pose.json"), "w") as f:
            json.dump({"T_cam_enu": sum(cls.T, [])}, f)
        r = run("bake", "--scene", os.path.join(d, "scene.json"), "--dome", "geodesic:2", "--out",
                os.path.join(d, "basis.skb"), "--samples", "2", "--quiet", "--json")
        assert r.returncode == 0, r.stderr
        cls.bake = json.loads(r.stdout.splitlines()[-1])

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def p(self, name):
        return os.path.join(self.dir, name)

    def render(self, *extra):
        return run("render", "--scene", self.p("scene.json"), "--basis", self.p("basis.skb"), "--sky", self.p("sky.json"),
                   "--camera", self.p("hmd.cameramodel"), "--background", self.p("bg.png"), *extra)

    def test_bake_reports_the_basis(self):
        self.assertEqual(self.bake["planes"], 1)
        self.assertEqual(self.bake["dome"], "geodesic:2")

    def test_relight_writes_one_exr_per_plane_with_timings(self):
        out = self.p("relit")
        r = run("relight", "--basis", self.p("basis.skb"), "--sky", self.p("sky.json"), "--out", out, "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.splitlines()[-1])
        self.assertTrue(os.path.exists(os.path.join(out, "ground.exr")))
        self.assertIn("recombine", j["timings_ms"])
        # one frame: the contiguous layout (the packed copy pays off over many frames)
        self.assertIs(j["packed_layout"], False)
        self.assertGreater(j["strips"]["streamed"], 0)

    def test_relight_refuses_a_sky_it_cannot_read_naming_file_and_field(self):
        with open(self.p("sky.json")) as f:
            good = json.load(f)
        cases = (("v99", lambda j: j.update(format_version=99), "format_version 99 is newer than this skyshade reads"),
                 ("nosun", lambda j: j.pop("sun"), "sun is missing"),
                 ("novisible", lambda j: j["sun"].pop("visible"), "sun.visible is missing"),
                 ("short", lambda j: j["S"].pop(), "S has"))
        for name, edit, words in cases:
            j = json.loads(json.dumps(good))
            edit(j)
            path = self.p(name + ".json")
            with open(path, "w") as f:
                json.dump(j, f)
            r = run("relight", "--basis", self.p("basis.skb"), "--sky", path, "--out", self.p("relit-" + name))
            self.assertEqual(r.returncode, 1, name + ": " + r.stderr)
            self.assertIn(path + ": " + words, r.stderr, name)

    def test_relight_reads_a_radiance_sky_vector_on_a_tregenza_basis(self):
        # A tregenza basis; the same sky as skyshade-sky JSON and as a Radiance sky vector
        # (genskyvec's layout: ground row first, no skyshade keys, so no separate sun).
        basis = self.p("tregenza.skb")
        r = run("bake", "--scene", self.p("scene.json"), "--dome", "tregenza", "--out", basis, "--samples", "2", "--quiet")
        self.assertEqual(r.returncode, 0, r.stderr)
        rgb = [1.5, 1.6, 1.8]  # W/sr/m^2, Radiance RGB, every patch
        head = "#?RADIANCE\ngenskyvec -m 1\nNROWS=146\nNCOLS=1\nNCOMP=3\nFORMAT=ascii\n\n"
        with open(self.p("sky.skyvec"), "w") as f:
            f.write(head + "0.1 0.1 0.1\n" + "".join("%g %g %g\n" % tuple(rgb) for _ in range(145)))
        r = run("relight", "--basis", basis, "--radiance-skyvec", self.p("sky.skyvec"), "--out", self.p("relit-vec"), "--json")
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.splitlines()[-1])
        self.assertEqual(j["dome"], "tregenza")
        self.assertIs(j["sun"]["visible"], False)
        self.assertTrue(os.path.exists(self.p("relit-vec/ground.exr")))
        # Refused, naming the file and what is wrong: a negative value (its row), a truncated
        # file, a sky on another dome than the basis's, both skies given.
        for name, text, words in (
                ("negative", head + "0 0 0\n" * 7 + "1 -2 1\n" + "0 0 0\n" * 138, "row 7 component 1 = -2 is negative"),
                ("cut", head + "0 0 0\n" * 100, "truncated"),
                ("reinhart2", head.replace("146", "578") + "0 0 0\n" * 578, "reinhart:2")):
            path = self.p(name + ".skyvec")
            with open(path, "w") as f:
                f.write(text)
            r = run("relight", "--basis", basis, "--radiance-skyvec", path, "--out", self.p("relit-" + name))
            self.assertEqual(r.returncode, 1, name + ": " + r.stderr)
            self.assertIn(words, r.stderr, name)
            if name != "reinhart2":
                self.assertIn(path, r.stderr, name)
        r = run("relight", "--basis", basis, "--radiance-skyvec", self.p("sky.skyvec"), "--sky", self.p("sky.json"),
                "--out", self.p("relit-both"))
        self.assertEqual(r.returncode, 2)

    def test_render_writes_the_frame_with_stage_timings(self):
        out = self.p("frame.png")
        r = self.render("--pose", self.p("pose.json"), "--out", out, "--json")
        if r.returncode == 1 and "EGL" in r.stderr:
            self.skipTest("EGL unavailable: " + r.stderr.strip())
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.splitlines()[-1])
        for k in ("recombine", "shade", "upload", "draw", "warp", "readback", "total"):
            self.assertIn(k, j["timings_ms"])
            self.assertGreaterEqual(j["timings_ms"][k], 0)
        self.assertEqual(j["image"], [320, 240])
        self.assertEqual(png_size(out), (320, 240))
        self.assertGreater(j["shading"]["sun_rays"], 0)
        # The same pose as 16 numbers on the command line, and as its inverse in a file.
        flat = ",".join(repr(v) for v in sum(self.T, []))
        r2 = self.render("--T-cam-enu", flat, "--out", self.p("frame2.png"))
        self.assertEqual(r2.returncode, 0, r2.stderr)
        with open(out, "rb") as a, open(self.p("frame2.png"), "rb") as b:
            self.assertEqual(a.read(), b.read())

    def test_issue28_bake_refuses_a_plane_far_from_the_model(self):
        with open(self.p("scene.json")) as f:
            scene = json.load(f)
        for field, value, says in (("origin_enu", [1e20, 0, 0], "origin_enu"), ("origin_enu", [5e4, 0, 0], "from the model"),
                                   ("texel_m", 1e308, "texel_m")):
            bad = json.loads(json.dumps(scene))
            bad["planes"][0][field] = value
            with open(self.p("far.json"), "w") as f:
                json.dump(bad, f)
            r = run("bake", "--scene", self.p("far.json"), "--dome", "geodesic:1", "--out", self.p("far.skb"), "--quiet")
            self.assertEqual(r.returncode, 1, r.stderr)
            self.assertIn(says, r.stderr)
            self.assertFalse(os.path.exists(self.p("far.skb")))

    def test_issue28_relight_checks_the_basis_planes_as_bake_does(self):
        def name(n):
            return lambda m: m["planes"][0].update(name=n)

        def field(k, v):
            return lambda m: m["planes"][0].update({k: v})
        outside = os.path.join(self.dir, "escaped.exr")
        cases = [(name("../../escaped"), "plane name"), (name(os.path.join(self.dir, "escaped")), "plane name"),
                 (name(""), "no name"), (lambda m: m["planes"].append(dict(m["planes"][0])), "duplicate plane name"),
                 (field("origin_enu", [1e20, 0, 0]), "origin_enu"), (field("texel_m", 1e308), "texel_m")]
        for k, (edit, says) in enumerate(cases):
            basis = self.p(f"hostile{k}.skb")
            rewrite_basis_meta(self.p("basis.skb"), basis, edit)
            out = self.p(f"relit-hostile{k}")
            r = run("relight", "--basis", basis, "--sky", self.p("sky.json"), "--out", os.path.join(out, "a", "b"))
            self.assertEqual(r.returncode, 1, f"{says}: {r.stderr}")
            self.assertIn(says, r.stderr)
            self.assertIn(basis, r.stderr)
            self.assertFalse(os.path.exists(outside))
            self.assertFalse(os.path.exists(out + ".exr") or os.path.exists(os.path.join(out, "a", "b", ".exr")))
        # The rewriter itself keeps a store valid: an unchanged copy relights.
        rewrite_basis_meta(self.p("basis.skb"), self.p("copy.skb"), lambda m: None)
        r = run("relight", "--basis", self.p("copy.skb"), "--sky", self.p("sky.json"), "--out", self.p("relit-copy"))
        self.assertEqual(r.returncode, 0, r.stderr)

    def test_render_errors(self):
        r = self.render("--out", self.p("x.png"))
        self.assertEqual(r.returncode, 2, "no pose is a usage error")
        r = self.render("--pose", self.p("pose.json"), "--T-cam-enu", "1,2", "--out", self.p("x.png"))
        self.assertEqual(r.returncode, 2, "two poses")
        r = self.render("--T-cam-enu", "1,2,3", "--out", self.p("x.png"))
        self.assertEqual(r.returncode, 2)
        r = self.render("--pose", self.p("missing.json"), "--out", self.p("x.png"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("missing.json", r.stderr)
        r = run("render", "--scene", self.p("scene.json"), "--basis", self.p("basis.skb"), "--sky", self.p("sky.json"),
                "--camera", self.p("hmd.cameramodel"), "--background", self.p("nothere.png"), "--pose",
                self.p("pose.json"), "--out", self.p("x.png"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("nothere.png", r.stderr)
        r = self.render("--pose", self.p("pose.json"), "--out", self.p("x.png"), "--shading", "bogus")
        self.assertEqual(r.returncode, 1)
        self.assertIn("bogus", r.stderr)


FIXTURES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures")


def read_ppm(path):
    """(width, height, bytes) of a binary P6 PPM as OpenCV writes it."""
    with open(path, "rb") as f:
        data = f.read()
    fields, at = [], 0
    while len(fields) < 4:
        while data[at:at + 1].isspace():
            at += 1
        end = at
        while not data[end:end + 1].isspace():
            end += 1
        fields.append(data[at:end])
        at = end
    assert fields[0] == b"P6" and fields[3] == b"255", fields
    return int(fields[1]), int(fields[2]), data[at + 1:]


class RuntimeGltfCli(unittest.TestCase):
    """The glTF building (fixtures/gltf-building) through bake and render from the command line."""

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        d = cls.dir = cls.tmp.name
        cls.gltf_dir = os.path.join(FIXTURES, "gltf-building")
        with open(os.path.join(cls.gltf_dir, "scene.json")) as f:
            scene = json.load(f)
        for model in ("house.glb", "house.gltf"):  # the same scene, the model by absolute path
            scene["model"] = os.path.join(cls.gltf_dir, model)
            with open(os.path.join(d, model + ".scene.json"), "w") as f:
                json.dump(scene, f)
        r = run("dome", "geodesic:2", "--json")
        assert r.returncode == 0, r.stderr
        n = json.loads(r.stdout.splitlines()[-1])["n_cells"]
        el, az = math.radians(50), math.radians(160)
        sun = [math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)]
        with open(os.path.join(d, "sky.json"), "w") as f:
            json.dump({"format": "skyshade-sky", "format_version": 1, "dome": "geodesic:2",
                       "S_rgb": [[400.0, 400.0, 400.0]] * n, "S": [400.0] * n,
                       "sun": {"visible": True, "dir_enu": sun, "illuminance": 80000, "clipped": False}}, f)
        write_png(os.path.join(d, "bg.png"), 1280, 720, lambda x, y: (40, 40, 40))
        r = run("bake", "--scene", os.path.join(d, "house.glb.scene.json"), "--dome", "geodesic:2", "--out",
                os.path.join(d, "basis.skb"), "--samples", "2", "--quiet", "--json")
        assert r.returncode == 0, r.stderr
        cls.bake = json.loads(r.stdout.splitlines()[-1])

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def p(self, name):
        return os.path.join(self.dir, name)

    def render(self, model, out, *extra):
        return run("render", "--scene", self.p(model + ".scene.json"), "--basis", self.p("basis.skb"),
                   "--sky", self.p("sky.json"), "--camera",
                   os.path.join(FIXTURES, "camera-models", "hmd1280-opencv8.cameramodel"),
                   "--background", self.p("bg.png"), "--pose", os.path.join(self.gltf_dir, "pose.json"),
                   "--out", out, *extra)

    def test_bake_reports_the_gltf_model(self):
        self.assertEqual(self.bake["model_triangles"], 34)
        m = self.bake["model"]
        self.assertEqual((m["format"], m["scene"], m["nodes"], m["primitives"], m["materials"]), ("glb", 1, 5, 4, 3))
        self.assertEqual((m["textures_averaged"], m["textures_ignored"]), (1, 0))
        self.assertTrue(m["with_albedo"])
        self.assertGreater(self.bake["tiles_stored"], 0, "the house casts a shadow on the ground")

    def test_render_shows_the_roof_in_its_colour_from_glb_and_gltf_alike(self):
        r = self.render("house.glb", self.p("glb.ppm"), "--json")
        if r.returncode == 1 and "EGL" in r.stderr:
            self.skipTest("EGL unavailable: " + r.stderr.strip())
        self.assertEqual(r.returncode, 0, r.stderr)
        j = json.loads(r.stdout.splitlines()[-1])
        self.assertTrue(j["shading"]["albedo_from_model"])
        self.assertEqual(j["shading"]["triangles"], 34)
        r = self.render("house.gltf", self.p("gltf.ppm"))
        self.assertEqual(r.returncode, 0, r.stderr)
        w, h, glb = read_ppm(self.p("glb.ppm"))
        self.assertEqual((w, h), (1280, 720))
        self.assertEqual(glb, read_ppm(self.p("gltf.ppm"))[2], "the .gltf and the .glb render the same")
        # Roof tiles (0.55, 0.12, 0.08): red well above green; plaster (0.8, 0.7, 0.5) stays warm
        # grey; --albedo only greys what has no material (the chimney), so the roof stays red.
        px = [glb[k:k + 3] for k in range(0, len(glb), 3)]  # P6: RGB
        roof = sum(1 for r_, g, b in px if r_ > 1.6 * g + 10 and g >= b)
        plaster = sum(1 for r_, g, b in px if r_ > g > b + 5 and r_ < 1.3 * g)
        self.assertGreater(roof, 5000, "roof-coloured pixels")
        self.assertGreater(plaster, 5000, "plaster-coloured pixels")
        r = self.render("house.glb", self.p("grey.ppm"), "--albedo", "0.2")
        self.assertEqual(r.returncode, 0, r.stderr)
        grey = read_ppm(self.p("grey.ppm"))[2]
        self.assertNotEqual(grey, glb, "the chimney took --albedo")
        px = [grey[k:k + 3] for k in range(0, len(grey), 3)]
        self.assertGreater(sum(1 for r_, g, b in px if r_ > 1.6 * g + 10 and g >= b), 0.9 * roof)

    def test_hostile_models_are_refused_naming_the_file(self):
        with open(os.path.join(self.gltf_dir, "house.gltf")) as f:
            gltf = json.load(f)
        gltf["buffers"][0]["uri"] = "../../../../etc/passwd"
        bad = self.p("escape.gltf")
        with open(bad, "w") as f:
            json.dump(gltf, f)
        with open(self.p("house.glb.scene.json")) as f:
            scene = json.load(f)
        for model, words in ((bad, "outside the model's folder"), (self.p("house.fbx"), "unknown format '.fbx'"),
                             (self.p("missing.glb"), "missing.glb")):
            scene["model"] = model
            with open(self.p("bad.scene.json"), "w") as f:
                json.dump(scene, f)
            r = run("bake", "--scene", self.p("bad.scene.json"), "--dome", "geodesic:1", "--out", self.p("x.skb"), "--quiet")
            self.assertEqual(r.returncode, 1, model + ": " + r.stderr)
            self.assertIn(words, r.stderr, model)
            self.assertIn(model, r.stderr, model)


if __name__ == "__main__":
    SKYSHADE = sys.argv.pop(1)
    unittest.main()
