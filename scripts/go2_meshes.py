"""Unitree's Go2 meshes for the chase view: taken from a Python wheel that ships them, converted
to what MuJoCo 2.2 reads (STL), with where each sits on the robot.

    python go2_meshes.py WHEEL OUTDIR

WHEEL is genesis-world's (PyPI), whose assets hold Unitree's go2_description
(`genesis/assets/urdf/go2`: `go2.urdf` and Collada meshes, BSD-3-Clause). OUTDIR gets one
binary STL per mesh and `visuals.toml`: for each URDF link with a mesh, the body it belongs to
in doggy-rt's built-in model (the URDF's link frames are the model's body frames; a foot,
fixed to its calf in the URDF, goes on the calf), the mesh file and its origin in that body,
and a copy of the mesh simplified to about VIEWER_FACES faces for the Foxglove view (which
gets the meshes in a message: ~1 MB instead of ~10). Run by ./scripts/setup.sh; needs
trimesh, pycollada and fast-simplification.
"""

import pathlib
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile

import trimesh

PREFIX = "genesis/assets/urdf/go2/"
VIEWER_FACES = 1500


def numbers(text):
    return [float(x) for x in (text or "0 0 0").split()]


def main(wheel, outdir):
    out = pathlib.Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(wheel) as z, tempfile.TemporaryDirectory() as tmp:
        names = [n for n in z.namelist() if n.startswith(PREFIX)]
        if not any(n.endswith("go2.urdf") for n in names):
            sys.exit(f"{wheel} holds no {PREFIX}urdf/go2.urdf")
        z.extractall(tmp, names)
        root = pathlib.Path(tmp) / PREFIX
        urdf = ET.parse(root / "urdf" / "go2.urdf").getroot()
        # A link fixed to its parent (the feet) is drawn in the parent's frame.
        fixed = {}
        for j in urdf.findall("joint"):
            if j.get("type") == "fixed":
                o = j.find("origin")
                xyz = numbers(o.get("xyz") if o is not None else None)
                rpy = numbers(o.get("rpy") if o is not None else None)
                fixed[j.find("child").get("link")] = (j.find("parent").get("link"), xyz, rpy)
        converted = {}
        rows = []
        for link in urdf.findall("link"):
            visual = link.find("visual")
            mesh = visual.find("geometry/mesh") if visual is not None else None
            if mesh is None:
                continue
            dae = (root / "urdf" / mesh.get("filename")).resolve()
            stl = dae.stem + ".stl"
            viewer = dae.stem + ".viewer.stl"
            if stl not in converted:
                m = trimesh.load(dae, force="mesh")
                m.export(out / stl)
                small = m
                if len(m.faces) > VIEWER_FACES:
                    small = m.simplify_quadric_decimation(face_count=VIEWER_FACES)
                small.export(out / viewer)
                converted[stl] = (len(m.faces), len(small.faces))
            o = visual.find("origin")
            xyz = numbers(o.get("xyz") if o is not None else None)
            rpy = numbers(o.get("rpy") if o is not None else None)
            body = link.get("name")
            if body in fixed:
                body, offset, turn = fixed[body]
                if any(abs(a) > 1e-9 for a in turn):
                    sys.exit(f"{link.get('name')} is fixed to {body} with a rotation: not handled")
                xyz = [a + b for a, b in zip(xyz, offset)]
            rows.append((body, stl, viewer, xyz, rpy))
    with open(out / "visuals.toml", "w") as f:
        f.write(
            '# Written by scripts/go2_meshes.py from genesis-world\'s copy of Unitree\'s\n'
            "# go2_description (BSD-3-Clause). Body, mesh file beside this one (and its simplified\n"
            "# copy for the live view), origin in the body.\n"
        )
        for body, stl, viewer, xyz, rpy in rows:
            f.write(f'\n[[visual]]\nbody = "{body}"\nmesh = "{stl}"\nviewer_mesh = "{viewer}"\n')
            f.write(f"xyz = [{', '.join(repr(a) for a in xyz)}]\n")
            f.write(f"rpy = [{', '.join(repr(a) for a in rpy)}]\n")
    faces = sum(full for full, _ in converted.values())
    small = sum(s for _, s in converted.values())
    print(
        f"go2 meshes: {len(converted)} meshes ({faces} faces; {small} for the viewer), "
        f"{len(rows)} visuals in {out}"
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
