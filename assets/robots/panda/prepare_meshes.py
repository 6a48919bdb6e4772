#!/usr/bin/env python3
"""Re-exports the Franka Emika Panda ("FER") and Franka Hand visual meshes that panda_meshes.urdf uses.

Run by hand (not by the tests), standard library only, from anywhere:

    git clone https://github.com/frankarobotics/franka_description franka
    git -C franka checkout 566ba44abc48be2fca16050c406562e22f85793b
    python3 assets/robots/panda/prepare_meshes.py --franka franka

It checks each source file against its pinned git blob id, then writes meshes/*.dae beside this script
(and the LICENSE), one file per source file and diffuse colour: the vertices as the source's COLLADA
scene draws them (node transforms and unit applied, so every reader gets the same geometry: the link
meshes carry node translations of 3 mm to 259 mm, and mesh-loader 0.1.13 skips one it deems "near
identity", within 0.01), rounded to 0.1 um, shared between triangles; no normals. No triangle is
dropped, moved or decimated. It prints the table that SOURCES.md carries.
"""
import argparse
import pathlib
import shutil
import sys

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import collada_io  # noqa: E402

REPO, COMMIT = "frankarobotics/franka_description", "566ba44abc48be2fca16050c406562e22f85793b"
FILES = {  # path in franka_description @ 566ba44a -> git blob id
    "LICENSE": "d20a48b115694fa05de521256f87beaf5024fd83",
    "meshes/robot_arms/fer/visual/link0.dae": "cf4e66fb1da3227c83b7e020db53ca02901a4cb6",
    "meshes/robot_arms/fer/visual/link1.dae": "55923df1925416ff98d7589120544f9a3ad349a2",
    "meshes/robot_arms/fer/visual/link2.dae": "c6d9af33a9d39bda0b8985f84b443702a8c19deb",
    "meshes/robot_arms/fer/visual/link3.dae": "4984527a447e7414d63fb3c14590a29eb0cc6ed2",
    "meshes/robot_arms/fer/visual/link4.dae": "1f2c9eb87ae885531630170a7f1771a0962548fd",
    "meshes/robot_arms/fer/visual/link5.dae": "f804ac71b8c73a2d15c7d7396420f838b2f7c8c2",
    "meshes/robot_arms/fer/visual/link6.dae": "1361b4aab70f823f66c439c16f9a026773577f62",
    "meshes/robot_arms/fer/visual/link7.dae": "6a7bc35b4c974d07389f430716e5b7e6535be2b0",
    "meshes/robot_ee/franka_hand_white/visual/hand.dae": "5f3667d4804f13702d5775ba97e77145bda1a736",
    "meshes/robot_ee/franka_hand_white/visual/finger.dae": "1a8f58e77efccdbe99ddef0cd3ecd92f0b8fc244",
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--franka", required=True, help="checkout of frankarobotics/franka_description")
    args = parser.parse_args()
    out_dir = HERE / "meshes"
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.dae"):
        old.unlink()
    print("| file | source file | rgba | source materials | vertices | triangles | bytes |")
    print("|---|---|---|---|---|---|---|")
    for path, blob in FILES.items():
        src = pathlib.Path(args.franka) / path
        got = collada_io.git_blob_id(src)
        if got != blob:
            sys.exit(f"{src}: git blob {got}, expected {blob} (check out {REPO} at {COMMIT})")
        if path == "LICENSE":
            shutil.copyfile(src, out_dir / "LICENSE")
            continue
        note = f"{REPO} {COMMIT[:8]} {path}, re-exported by assets/robots/panda/prepare_meshes.py"
        for file, rgba, names, nv, nt in collada_io.export_by_colour(src, out_dir, pathlib.Path(path).stem, note):
            row = (file, path, " ".join(f"{c:.4g}" for c in rgba), ", ".join(names), nv, nt, (out_dir / file).stat().st_size)
            print("| " + " | ".join(str(x) for x in row) + " |")


if __name__ == "__main__":
    main()
