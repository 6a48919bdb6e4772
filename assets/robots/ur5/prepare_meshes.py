#!/usr/bin/env python3
"""Re-exports the UR5 (CB3) and Robotiq 2F-85 visual meshes that ur5_meshes.urdf uses, from their sources.

Run by hand (not by the tests), standard library only, from anywhere:

    git clone https://github.com/UniversalRobots/Universal_Robots_ROS2_Description ur
    git -C ur checkout 2221ec0f720fb1af99339eb891639b499b62f1da
    git clone https://github.com/PickNikRobotics/ros2_robotiq_gripper robotiq
    git -C robotiq checkout 3b6cf8ff9106384e72c23de7d3ba989fb6b41141
    python3 assets/robots/ur5/prepare_meshes.py --ur ur --robotiq robotiq

It checks each source file against its pinned git blob id, then writes meshes/ur5/*.dae and
meshes/robotiq_2f85/*.dae beside this script (and the two LICENSE files), one file per source file and
diffuse colour: the vertices as the source's COLLADA scene draws them (node transforms and unit applied,
so every reader gets the same geometry: mesh-loader 0.1.13 skips a node transform it deems "near
identity", within 0.01, e.g. a 3 mm shift), rounded to 0.1 um, shared between triangles; no normals.
No triangle is dropped, moved or decimated. It prints the table that SOURCES.md carries.
"""
import argparse
import pathlib
import shutil
import sys

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import collada_io  # noqa: E402

UR_FILES = {  # path in Universal_Robots_ROS2_Description @ 2221ec0f -> git blob id
    "LICENSE": "574ef07902908574cba9a471d7e5eb0b684691e4",
    "meshes/ur5/visual/base.dae": "8c23e57744c050d913de310817c0d366ab0105eb",
    "meshes/ur5/visual/shoulder.dae": "a76c264285d277388ecd4c5411c98ae6203177ef",
    "meshes/ur5/visual/upperarm.dae": "867152a356038791e75a19cf1f0b089e7a070d8e",
    "meshes/ur5/visual/forearm.dae": "6c3bb2c6af7a6b32e442ab9e3bfb7496b7265472",
    "meshes/ur5/visual/wrist1.dae": "1d85d3c7fc6dc4bd2a9ce009db208ac1866a687a",
    "meshes/ur5/visual/wrist2.dae": "f56dde3e15672d3dc9ba1f03a372a19c4b3f8c5d",
    "meshes/ur5/visual/wrist3.dae": "09043d8aec6aa72e4d71fc5049b0c04c90cc6da3",
}
ROBOTIQ_DIR = "robotiq_description/meshes/visual/2f_85/"
ROBOTIQ_FILES = {  # path in ros2_robotiq_gripper @ 3b6cf8ff -> git blob id
    "LICENSE": "4cff3dc4ae1bd9aa6cdcd2e530de850ad3a3ce11",
    ROBOTIQ_DIR + "robotiq_base.dae": "a50da3e3912bdb143aa61a171ce520fd47f70cfe",
    ROBOTIQ_DIR + "ur_to_robotiq_adapter.dae": "83fbb19588a03fc88cf3e5c062f3c04530428d23",
    ROBOTIQ_DIR + "left_finger_tip.dae": "4eef71eb97eae1d65ec2d808bec176afa88e6963",
    ROBOTIQ_DIR + "right_finger_tip.dae": "bd06f8bac66aca5fccdbbd1adf3c50be41989177",
    ROBOTIQ_DIR + "left_finger.dae": "a29253a6d5b73ec690e693794ec6f94b44cbf2e9",
    ROBOTIQ_DIR + "right_finger.dae": "7e36470f83130be8b07ff13e1dee2008b3590597",
    ROBOTIQ_DIR + "left_knuckle.dae": "3e4145f5d134f6e6dce6dfa658c1e3268d76cca0",
    ROBOTIQ_DIR + "right_knuckle.dae": "d34c9cdb3f791b6f98a39f136a23077c703bfe45",
    ROBOTIQ_DIR + "left_inner_knuckle.dae": "73e503611ffc68c3acb9888ab7e737b7e152e5db",
    ROBOTIQ_DIR + "right_inner_knuckle.dae": "95bc480dae6211f2e8e46ac7015977ca16de01da",
}


def export(root, files, out_dir, repo, commit):
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.dae"):
        old.unlink()
    rows = []
    for path, blob in files.items():
        src = pathlib.Path(root) / path
        got = collada_io.git_blob_id(src)
        if got != blob:
            sys.exit(f"{src}: git blob {got}, expected {blob} (check out {repo} at {commit})")
        if path == "LICENSE":
            shutil.copyfile(src, out_dir / "LICENSE")
            continue
        note = f"{repo} {commit[:8]} {path}, re-exported by assets/robots/ur5/prepare_meshes.py"
        for file, rgba, names, nv, nt in collada_io.export_by_colour(src, out_dir, pathlib.Path(path).stem, note):
            rows.append((f"{out_dir.name}/{file}", path, " ".join(f"{c:.4g}" for c in rgba), ", ".join(names), nv, nt,
                         (out_dir / file).stat().st_size))
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ur", required=True, help="checkout of UniversalRobots/Universal_Robots_ROS2_Description")
    parser.add_argument("--robotiq", required=True, help="checkout of PickNikRobotics/ros2_robotiq_gripper")
    args = parser.parse_args()
    rows = export(args.ur, UR_FILES, HERE / "meshes/ur5", "UniversalRobots/Universal_Robots_ROS2_Description",
                  "2221ec0f720fb1af99339eb891639b499b62f1da")
    rows += export(args.robotiq, ROBOTIQ_FILES, HERE / "meshes/robotiq_2f85", "PickNikRobotics/ros2_robotiq_gripper",
                   "3b6cf8ff9106384e72c23de7d3ba989fb6b41141")
    print("| file | source file | rgba | source materials | vertices | triangles | bytes |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(str(x) for x in row) + " |")


if __name__ == "__main__":
    main()
