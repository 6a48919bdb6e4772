"""pyrender baseline for benches/render.rs: the same two-arm UR5 skeleton (6 striped joint spheres +
gripper sphere + 6 link cylinders + 3 finger/palm boxes per arm, the fixture of tests/common/mod.rs),
flat-shaded, rendered with readback (colour + depth, pyrender's default) at 128x128 and 512x512.

Run:  PYOPENGL_PLATFORM=egl python benches/pyrender_baseline.py   (or =osmesa with libosmesa6)
Needs: pip install -r python/requirements-bench.txt; Debian libegl1 libegl-mesa0 libgl1-mesa-dri.
Prints frames per second per size.
"""

import math
import os
import sys
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np  # noqa: E402
import pyrender  # noqa: E402
import trimesh  # noqa: E402

UR5 = [
    ((0.0, 0.0, 0.089159), (0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((-0.425, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((-0.39225, 0.0, 0.10915), (0.0, 0.0, 0.0)),
    ((0.0, -0.09465, 0.0), (math.pi / 2, 0.0, 0.0)),
    ((0.0, 0.0823, 0.0), (math.pi / 2, math.pi, math.pi)),
]
JOINT_COLOURS = [(255, 0, 0), (71, 240, 62), (218, 120, 240), (8, 239, 235), (255, 255, 0), (255, 140, 0)]


def rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    m = np.eye(4)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def origin(xyz, rpy):
    m = rot("z", rpy[2]) @ rot("y", rpy[1]) @ rot("x", rpy[0])
    m[:3, 3] = xyz
    return m


def ur5(base, q):
    frame = base @ rot("z", math.pi)
    joints = []
    for (xyz, rpy), qi in zip(UR5, q):
        frame = frame @ origin(xyz, rpy) @ rot("z", qi)
        joints.append(frame)
    tcp = frame @ origin((0, 0, 0.15), (0, 0, 0))
    return joints, tcp


def stripe_texture():
    tex = np.zeros((256, 256, 3), np.uint8)
    for start in range(0, 216, 48):
        tex[:, start:start + 24] = 255
    return tex


def striped_sphere(radius, colour, tex):
    mesh = trimesh.creation.uv_sphere(radius=radius, count=[16, 32])
    uv = mesh.vertices[:, :2] / (2 * radius) + 0.5  # GENIMA planar mapping
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
    material = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[c / 255 for c in colour] + [1.0],
        baseColorTexture=pyrender.Texture(source=tex, source_channels="RGB"),
    )
    return pyrender.Mesh.from_trimesh(mesh, material=material, smooth=False)


def solid(mesh, colour):
    material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[c / 255 for c in colour] + [1.0])
    return pyrender.Mesh.from_trimesh(mesh, material=material, smooth=False)


def build_scene():
    scene = pyrender.Scene(bg_color=[0, 0, 0, 1], ambient_light=[1, 1, 1])
    tex = stripe_texture()
    bases = [origin((0, 0.45, 0), (0, 0, -math.pi / 2)), origin((0, -0.45, 0), (0, 0, math.pi / 2))]
    qs = [[0.3, -1.2, 1.5, -1.9, -1.57, 0.0], [-0.3, -1.9, -1.5, -1.2, 1.57, 0.0]]
    link_colours = [(170, 200, 255), (255, 205, 150)]
    for base, q, link_colour in zip(bases, qs, link_colours):
        joints, tcp = ur5(base, q)
        for i, j in enumerate(joints):
            scene.add(striped_sphere(0.04, JOINT_COLOURS[i], tex), pose=j)
        grip = tcp @ origin((0, 0, -0.077), (0, 0, 0))
        scene.add(striped_sphere(0.03, (0, 90, 255), tex), pose=grip)
        points = [j[:3, 3] for j in joints] + [grip[:3, 3]]
        for a, b in zip(points[:-1], points[1:]):
            length = np.linalg.norm(b - a)
            if length < 1e-9:
                continue
            cyl = trimesh.creation.cylinder(radius=0.015, segment=np.stack([a, b]), sections=16)
            scene.add(solid(cyl, link_colour))
        for centre, size in [((0, 0, -0.041), (0.02, 0.1, 0.012)), ((0, 0.045, -0.01), (0.02, 0.01, 0.05)),
                             ((0, -0.045, -0.01), (0.02, 0.01, 0.05))]:
            scene.add(solid(trimesh.creation.box(extents=size), link_colour), pose=tcp @ origin(centre, (0, 0, 0)))
    return scene


def camera_pose():
    eye, target, up = np.array([2.0, 0.0, 1.3]), np.array([0.0, 0.0, 0.45]), np.array([0.0, 0.0, 1.0])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    opencv = np.eye(4)
    opencv[:3, 0], opencv[:3, 1], opencv[:3, 2], opencv[:3, 3] = x, y, z, eye
    return opencv @ rot("x", math.pi)  # OpenCV -> OpenGL camera axes


def main():
    scene = build_scene()
    pose = camera_pose()
    results = {}
    for size in (128, 512):
        f = 0.5 * size / math.tan(math.radians(30))
        cam = pyrender.IntrinsicsCamera(fx=f, fy=f, cx=size / 2 - 0.5, cy=size / 2 - 0.5, znear=0.01, zfar=20)
        node = scene.add(cam, pose=pose)
        renderer = pyrender.OffscreenRenderer(size, size)
        flags = pyrender.RenderFlags.FLAT
        for _ in range(10):
            renderer.render(scene, flags=flags)
        n = 200 if size == 128 else 100
        start = time.perf_counter()
        for _ in range(n):
            colour, _depth = renderer.render(scene, flags=flags)
        fps = n / (time.perf_counter() - start)
        results[size] = fps
        print(f"pyrender {os.environ['PYOPENGL_PLATFORM']} {size}x{size}: {fps:.1f} fps")
        if len(sys.argv) > 1:
            import imageio
            imageio.imwrite(os.path.join(sys.argv[1], f"pyrender_{size}.png"), colour)
        renderer.delete()
        scene.remove_node(node)
    return results


if __name__ == "__main__":
    main()
