"""Copies the files the eight Meta-World task XMLs read (the XMLs, their includes, meshes and textures: about
11 MB of metaworld's 39 MB of assets) from the installed metaworld package into DEST/metaworld/assets, with an
empty DEST/metaworld/__init__.py. With DEST on PYTHONPATH, ``envs.metaworld_port`` finds them as it finds the
package (``importlib.util.find_spec``). This is for machines where the metaworld wheel (37 MB) does not fit, e.g.
the GPU device tool's 64 MiB working tree:

    python tools/metaworld_assets.py .mw        # then carry ".mw" and add $PWD/.mw to PYTHONPATH there
"""
from __future__ import annotations

import argparse
import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.metaworld_port import TASKS, metaworld_asset_dir  # noqa: E402

FILE_ATTRS = ("file", "fileright", "fileleft", "fileup", "filedown", "filefront", "fileback")


def referenced(xml: Path, dirs: dict, seen: set) -> set:
    """Every file ``xml`` reads, following includes; ``dirs`` carries the compiler's meshdir/texturedir, which
    MuJoCo takes relative to the top-level XML and which an included file may set."""
    if xml in seen:
        return set()
    seen.add(xml)
    files = {xml}
    for el in ET.parse(xml).getroot().iter():
        if el.tag == "compiler":
            for k in ("meshdir", "texturedir", "assetdir"):
                if k in el.attrib:
                    dirs[k] = el.attrib[k]
        elif el.tag == "include":
            files |= referenced((xml.parent / el.attrib["file"]).resolve(), dirs, seen)
        elif el.tag in ("mesh", "texture", "hfield", "skin"):
            for k in FILE_ATTRS:
                if k in el.attrib:
                    base = dirs.get("meshdir" if el.tag in ("mesh", "skin") else "texturedir", dirs.get("assetdir", ""))
                    files.add((dirs["root"] / base / el.attrib[k]).resolve())
    return files


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dest")
    a = p.parse_args()
    src = metaworld_asset_dir().resolve()
    out = Path(a.dest) / "metaworld"
    files = set()
    for task in TASKS.values():
        xml = (src / task.xml).resolve()
        files |= referenced(xml, {"root": xml.parent}, set())
    missing = [f for f in files if not f.exists()]
    if missing:
        raise SystemExit(f"referenced but not found: {missing}")
    for f in sorted(files):
        target = out / "assets" / f.relative_to(src)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, target)
    (out / "__init__.py").write_text("# Meta-World's task assets only (tools/metaworld_assets.py); not the package.\n")
    size = sum(f.stat().st_size for f in files)
    print(f"copied {len(files)} files ({size / 1e6:.1f} MB) to {out / 'assets'}")


if __name__ == "__main__":
    main()
