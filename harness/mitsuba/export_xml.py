"""Export a scene as a Mitsuba 3 XML file with its meshes as binary PLY and the environment as a
float32 EXR, so ``mitsuba scene.xml`` renders the same image as :func:`harness.reference.render_reference`.

PLY files carry positions, the per-vertex normals (nx, ny, nz) and faces: exactly the arrays of the
in-memory scene (float32, as Mitsuba stores them).
"""
from __future__ import annotations

import os
from xml.sax.saxutils import quoteattr

import numpy as np

from prt.errors import InputError


def write_ply(path, positions, faces, normals=None) -> None:
    """Binary little-endian PLY: float32 x y z (and nx ny nz), uchar-count int32 face lists; atomic."""
    from prt.io import atomic_path

    p = np.ascontiguousarray(positions, np.float32)
    f = np.ascontiguousarray(faces, np.int32)
    if p.ndim != 2 or p.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{path}: need positions (n, 3) and faces (m, 3), got {p.shape} and {f.shape}")
    props = ["x", "y", "z"]
    cols = [p]
    if normals is not None:
        props += ["nx", "ny", "nz"]
        cols.append(np.ascontiguousarray(normals, np.float32))
    vert = np.concatenate(cols, axis=1).astype("<f4")
    header = "ply\nformat binary_little_endian 1.0\n"
    header += f"element vertex {len(p)}\n" + "".join(f"property float {n}\n" for n in props)
    header += f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    face_rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["i"] = f
    with atomic_path(path, suffix=".ply") as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(vert.tobytes())
            fh.write(face_rec.tobytes())


def _v(x) -> str:
    return ", ".join(f"{float(c):.9g}" for c in x)


def export_mitsuba_xml(scene, out_dir, spp: int = 256, seed: int = 0) -> str:
    """Write ``out_dir/scene.xml``, ``out_dir/meshes/NNN_name.ply`` and ``out_dir/envmap.exr``.

    Returns the path of scene.xml. Render it with ``mitsuba -m llvm_ad_rgb scene.xml`` (or
    ``mi.load_file``); it uses the same sensor, film, integrator, sampler and shape order as
    :func:`harness.reference.scene_dict`.
    """
    from harness.paths import output_path, relative_name, safe_name
    from prt.io import atomic_path
    from prt.lighting.envmap import write_exr

    if int(spp) < 1:
        raise InputError(f"spp: must be >= 1, got {spp}")
    out_dir = os.fspath(out_dir)
    os.makedirs(os.path.join(out_dir, "meshes"), exist_ok=True)
    write_exr(os.path.join(out_dir, "envmap.exr"), scene.environment.latlong)
    cam = scene.camera
    lines = ['<scene version="3.0.0">',
             '    <integrator type="direct"/>',
             '    <sensor type="perspective">',
             f'        <float name="fov" value="{float(cam.fov):.9g}"/>',
             '        <string name="fov_axis" value="x"/>',
             '        <transform name="to_world">',
             f'            <lookat origin="{_v(cam.origin)}" target="{_v(cam.target)}" up="{_v(cam.up)}"/>',
             '        </transform>',
             '        <sampler type="independent">',
             f'            <integer name="sample_count" value="{int(spp)}"/>',
             f'            <integer name="seed" value="{int(seed)}"/>',
             '        </sampler>',
             '        <film type="hdrfilm">',
             f'            <integer name="width" value="{int(cam.width)}"/>',
             f'            <integer name="height" value="{int(cam.height)}"/>',
             '            <rfilter type="box"/>',
             '            <string name="pixel_format" value="rgb"/>',
             '            <string name="component_format" value="float32"/>',
             '        </film>',
             '    </sensor>',
             '    <emitter type="envmap">',
             '        <string name="filename" value="envmap.exr"/>',
             '        <transform name="to_world">',
             f'            <rotate y="1" angle="{float(scene.environment.rotate_y):.9g}"/>',
             '        </transform>',
             '    </emitter>']
    for i, o in enumerate(scene.objects):
        file = f"{i:03d}_{safe_name(o.name)}.ply"
        rel = relative_name("meshes", file)
        write_ply(output_path(out_dir, "meshes", file), o.positions, o.faces, o.normals)
        lines += [f'    <shape type="ply" id={quoteattr(f"shape_{i:03d}")}>',
                  f'        <string name="filename" value="{rel}"/>',
                  '        <boolean name="face_normals" value="false"/>',
                  '        <bsdf type="diffuse">',
                  f'            <rgb name="reflectance" value="{_v(o.albedo)}"/>',
                  '        </bsdf>',
                  '    </shape>']
    lines.append("</scene>\n")
    path = os.path.join(out_dir, "scene.xml")
    with atomic_path(path, suffix=".xml") as tmp:
        with open(tmp, "w") as f:
            f.write("\n".join(lines))
    return path
