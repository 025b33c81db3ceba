#!/usr/bin/env python3
"""The module layering of docs/ARCHITECTURE.md, checked against the code and the build.

For each module: every skyshade header it includes, every skyshade target its CMakeLists links,
and every third-party library header it includes must be one the architecture allows. Private
headers (a module's src/) are included only from that module. A new arrow between modules is a
change to ALLOWED below and to docs/ARCHITECTURE.md together.

usage: layering_test.py SOURCE_DIR
"""
import pathlib
import re
import sys
import unittest

# module -> the modules it may depend on (its own headers are always allowed).
ALLOWED = {
    "base": set(),
    "calib": {"base"},
    "luminance": {"base", "calib"},
    "runtime": {"base", "calib", "luminance"},
    "capture": {"base"},
    "sim": {"base", "calib", "luminance", "runtime", "capture"},
    "session": {"base", "calib", "luminance", "runtime", "capture"},
    "cli": {"base", "calib", "luminance", "runtime", "capture", "sim", "session"},
}
MODULES = [m for m in ALLOWED if m != "cli"]

# Third-party headers that only their owning modules may include: one module speaks each library
# (sim's fake camera speaks V4L2's ioctl protocol to capture's seam).
OWNED = [
    (re.compile(r"^(arv\.h|arv[a-z]*\.h)$"), {"capture"}),
    (re.compile(r"^(linux/videodev2\.h|libv4l2\.h|libv4lconvert\.h)$"), {"capture", "sim"}),
    (re.compile(r"^embree3/"), {"runtime"}),
    (re.compile(r"^(EGL|GL|GLES\d?)/"), {"runtime"}),
    (re.compile(r"^tiny_gltf\.h$"), {"runtime"}),
    (re.compile(r"^(apriltag\.h|tag\w+\.h|apriltag/)"), {"calib"}),
    (re.compile(r"^ceres/"), {"calib"}),
    (re.compile(r"^(mrcal/|mrcal\.h)"), {"calib"}),
    (re.compile(r"^suitesparse/"), {"calib"}),
    (re.compile(r"^GeographicLib/"), {"calib"}),
    (re.compile(r"^opencv2/aruco"), {"calib"}),
    (re.compile(r"^zlib\.h$"), {"calib"}),
]

INCLUDE = re.compile(r'^\s*#\s*include\s*([<"])([^>"]+)[>"]', re.M)


def header_module(path):
    """The module a skyshade header belongs to, or None for a header that is not skyshade's."""
    if path in ("skyshade/error.hpp", "skyshade/ignore_leaks.hpp"):
        return "base"
    m = re.match(r"^skyshade/(\w+)/", path)
    return m.group(1) if m else None


def sources(root, module):
    folder = root / module
    return sorted(p for p in folder.rglob("*") if p.suffix in (".cpp", ".hpp", ".h") and "build" not in p.parts)


class Layering(unittest.TestCase):
    root = None

    def test_every_module_folder_is_in_the_table(self):
        for cmake in self.root.glob("*/CMakeLists.txt"):
            if "skyshade_module(" in cmake.read_text():
                self.assertIn(cmake.parent.name, ALLOWED, f"{cmake}: a module the layering table does not know")

    def test_includes_follow_the_layers(self):
        bad = []
        for module in ALLOWED:
            allowed = ALLOWED[module] | {module}
            for f in sources(self.root, module):
                for kind, inc in INCLUDE.findall(f.read_text(errors="replace")):
                    owner = header_module(inc)
                    if owner is not None and owner not in allowed:
                        bad.append(f"{f.relative_to(self.root)}: includes {inc} ({owner} is not below {module})")
                    if re.match(r"^skyshade/\w+/testing/", inc) and (owner != module or "src" not in f.parts):
                        bad.append(f"{f.relative_to(self.root)}: includes {inc} (test support: tests/, bench/ only)")
                    if kind == '"' and owner is None and "/" in inc:
                        target = (f.parent / inc).resolve()
                        if self.root / module not in target.parents:
                            bad.append(f"{f.relative_to(self.root)}: includes {inc} from outside {module}/")
        self.assertEqual(bad, [], "\n" + "\n".join(bad))

    def test_test_support_stays_out_of_cli(self):
        bad = []
        for f in sorted((self.root / "cli").rglob("*.[ch]pp")):
            for _, inc in INCLUDE.findall(f.read_text(errors="replace")):
                if re.match(r"^skyshade/\w+/testing/", inc):
                    bad.append(f"{f.relative_to(self.root)}: includes the test-support header {inc}")
        self.assertEqual(bad, [], "\n" + "\n".join(bad))

    def test_private_headers_stay_in_their_module(self):
        bad = []
        for folder in ("tests", "bench", "cli"):
            for f in sorted((self.root / folder).rglob("*.[ch]pp")):
                for _, inc in INCLUDE.findall(f.read_text(errors="replace")):
                    if re.search(r"(^|/)(%s)/src/" % "|".join(MODULES), inc):
                        bad.append(f"{f.relative_to(self.root)}: includes the private header {inc}")
        self.assertEqual(bad, [], "\n" + "\n".join(bad))

    def test_third_party_libraries_have_one_owner(self):
        bad = []
        for module in ALLOWED:
            for f in sources(self.root, module):
                for kind, inc in INCLUDE.findall(f.read_text(errors="replace")):
                    if kind != "<":
                        continue
                    for pattern, owners in OWNED:
                        if pattern.search(inc) and module not in owners:
                            bad.append(f"{f.relative_to(self.root)}: includes <{inc}>, owned by {sorted(owners)}")
        self.assertEqual(bad, [], "\n" + "\n".join(bad))

    def test_links_follow_the_layers(self):
        bad = []
        for module in ALLOWED:
            text = (self.root / module / "CMakeLists.txt").read_text()
            for target in sorted(set(re.findall(r"skyshade::(\w+)", text))):
                if target in ("compile_options", module, module + "_testing"):
                    continue
                if target not in ALLOWED[module]:
                    bad.append(f"{module}/CMakeLists.txt links skyshade::{target}, not below {module}")
        self.assertEqual(bad, [], "\n" + "\n".join(bad))

    def test_the_table_has_no_cycle(self):
        state = {}

        def visit(m, path):
            if state.get(m) == "done":
                return
            self.assertNotEqual(state.get(m), "open", "cycle: " + " -> ".join(path + [m]))
            state[m] = "open"
            for d in ALLOWED[m]:
                visit(d, path + [m])
            state[m] = "done"

        for m in ALLOWED:
            visit(m, [])


if __name__ == "__main__":
    Layering.root = pathlib.Path(sys.argv.pop(1)).resolve()
    unittest.main(verbosity=1)
