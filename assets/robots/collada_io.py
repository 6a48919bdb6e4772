"""Reads COLLADA 1.4 visual meshes as a scene graph draws them, and writes the plain COLLADA files ropa ships.

Used by assets/robots/*/prepare_meshes.py (not by ropa, not by the tests). Standard library only.

Reading (`read_collada`): every `<instance_geometry>` of the visual scene is one placed geometry; its
vertices are multiplied by the product of its node's and all ancestor nodes' transforms (`<matrix>`,
`<translate>`, `<rotate>`, `<scale>`, in document order: COLLADA composes them left to right, so the
first is outermost), then by the asset's `<unit meter>`; `<up_axis>` must be Z_UP (what all the sources
here use). `<triangles>` and `<polylist>` (triangulated as a fan) are read; their material is resolved
through `<bind_material>` to the effect's diffuse colour. That is what assimp, and so RViz and Gazebo,
draw. Geometries that no node instantiates are not drawn and are skipped.

Writing (`write_collada`): one geometry, positions and one `<triangles>` list, a node with no
transform, unit 1 m, Z up, one material with the given diffuse colour and no normals or texture
coordinates, so that any reader (mesh-loader, assimp, trimesh) gets exactly the listed vertices.
"""
import math
import xml.etree.ElementTree as ET

NS = "{http://www.collada.org/2005/11/COLLADASchema}"


def _floats(text):
    return [float(x) for x in text.split()] if text else []


def _ints(text):
    return [int(x) for x in text.split()] if text else []


def _matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def _identity():
    return [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]


def _node_transform(node):
    """The node's own transform: its transformation elements composed in document order."""
    out = _identity()
    for child in node:
        tag = child.tag[len(NS):]
        v = _floats(child.text)
        if tag == "matrix":
            m = [v[4 * i:4 * i + 4] for i in range(4)]
        elif tag == "translate":
            m = _identity()
            m[0][3], m[1][3], m[2][3] = v
        elif tag == "scale":
            m = _identity()
            m[0][0], m[1][1], m[2][2] = v
        elif tag == "rotate":
            x, y, z, deg = v
            n = math.sqrt(x * x + y * y + z * z)
            x, y, z = x / n, y / n, z / n
            c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
            t = 1 - c
            m = [[t * x * x + c, t * x * y - s * z, t * x * z + s * y, 0.0],
                 [t * x * y + s * z, t * y * y + c, t * y * z - s * x, 0.0],
                 [t * x * z - s * y, t * y * z + s * x, t * z * z + c, 0.0],
                 [0.0, 0.0, 0.0, 1.0]]
        elif tag in ("lookat", "skew"):
            raise ValueError(f"unsupported node transform <{tag}>")
        else:
            continue
        out = _matmul(out, m)
    return out


def _colors(root):
    """material id -> (material name, diffuse rgba of its effect, or None)."""
    effects = {}
    for effect in root.iter(NS + "effect"):
        color = None
        for diffuse in effect.iter(NS + "diffuse"):
            c = diffuse.find(NS + "color")
            if c is not None:
                color = tuple(_floats(c.text))
        effects[effect.get("id")] = color
    out = {}
    for material in root.iter(NS + "material"):
        inst = material.find(NS + "instance_effect")
        if inst is not None:
            out[material.get("id")] = (material.get("name") or material.get("id"), effects.get(inst.get("url").lstrip("#")))
    return out


def _primitives(geometry):
    """[(material symbol, [(i, j, k) position index triples]), ...], positions [(x, y, z), ...]"""
    mesh = geometry.find(NS + "mesh")
    sources = {}
    for src in mesh.findall(NS + "source"):
        arr = src.find(NS + "float_array")
        acc = src.find(f"{NS}technique_common/{NS}accessor")
        stride = int(acc.get("stride", "1"))
        vals = _floats(arr.text)
        sources[src.get("id")] = [tuple(vals[i:i + stride]) for i in range(0, len(vals), stride)]
    vertices = mesh.find(NS + "vertices")
    vid = vertices.get("id")
    pos_src = [i.get("source").lstrip("#") for i in vertices.findall(NS + "input") if i.get("semantic") == "POSITION"][0]
    positions = [p[:3] for p in sources[pos_src]]
    prims = []
    for prim in mesh:
        tag = prim.tag[len(NS):]
        if tag not in ("triangles", "polylist", "polygons", "trifans", "tristrips"):
            continue  # <lines>, <linestrips> have no surface: no mask, no depth
        if tag not in ("triangles", "polylist"):
            raise ValueError(f"unsupported primitive <{tag}> in {geometry.get('id')}")
        inputs = prim.findall(NS + "input")
        stride = max(int(i.get("offset")) for i in inputs) + 1
        voff = [int(i.get("offset")) for i in inputs if i.get("semantic") == "VERTEX" and i.get("source").lstrip("#") == vid][0]
        idx = _ints(prim.find(NS + "p").text)
        corners = idx[voff::stride]
        counts = [3] * (len(corners) // 3) if tag == "triangles" else _ints(prim.find(NS + "vcount").text)
        tris, at = [], 0
        for n in counts:
            poly = corners[at:at + n]
            at += n
            tris.extend((poly[0], poly[k], poly[k + 1]) for k in range(1, n - 1))
        assert at == len(corners), geometry.get("id")
        prims.append((prim.get("material"), tris))
    return positions, prims


def read_collada(path):
    """[(material name, rgba or None, [((x, y, z), (x, y, z), (x, y, z)), ...]) per drawn primitive], in metres."""
    root = ET.parse(path).getroot()
    asset = root.find(NS + "asset")
    unit = asset.find(NS + "unit") if asset is not None else None
    meter = float(unit.get("meter", "1")) if unit is not None else 1.0
    up = asset.find(NS + "up_axis") if asset is not None else None
    if up is not None and up.text.strip() != "Z_UP":
        raise ValueError(f"{path}: up_axis {up.text.strip()} is not handled")
    colors = _colors(root)
    geometries = {g.get("id"): g for g in root.iter(NS + "geometry")}
    scene_url = root.find(f"{NS}scene/{NS}instance_visual_scene").get("url").lstrip("#")
    scene = [s for s in root.iter(NS + "visual_scene") if s.get("id") == scene_url][0]
    out = []

    def walk(node, parent):
        world = _matmul(parent, _node_transform(node))
        if node.find(NS + "instance_node") is not None:
            raise ValueError(f"{path}: <instance_node> is not handled")
        for inst in node.findall(NS + "instance_geometry"):
            bind = {im.get("symbol"): im.get("target").lstrip("#") for im in inst.iter(NS + "instance_material")}
            positions, prims = _primitives(geometries[inst.get("url").lstrip("#")])
            placed = []
            for x, y, z in positions:
                p = [sum(world[i][k] * c for k, c in enumerate((x, y, z, 1.0))) * meter for i in range(3)]
                placed.append(tuple(p))
            for symbol, tris in prims:
                name, rgba = colors.get(bind.get(symbol, symbol), (symbol, None))
                out.append((name, rgba, [(placed[i], placed[j], placed[k]) for i, j, k in tris]))
        for child in node.findall(NS + "node"):
            walk(child, world)

    for node in scene.findall(NS + "node"):
        walk(node, _identity())
    return out


def fmt_coord(v):
    """A coordinate in metres to 0.1 um, shortest text."""
    s = f"{v:.7f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def index_triangles(triangles):
    """Shared vertex list and index triples of a triangle soup, after rounding to 0.1 um (every triangle
    kept, also one that rounding collapses). Returns (positions as text triples, [(i, j, k)])."""
    index, positions, tris = {}, [], []
    for tri in triangles:
        ids = []
        for p in tri:
            key = tuple(fmt_coord(c) for c in p)
            if key not in index:
                index[key] = len(positions)
                positions.append(key)
            ids.append(index[key])
        tris.append(tuple(ids))
    return positions, tris


def write_collada(path, name, rgba, triangles, note):
    """Writes `triangles` (a soup of ((x,y,z),)*3 in metres) as one plain COLLADA geometry."""
    positions, tris = index_triangles(triangles)
    color = " ".join(repr(float(c)) for c in rgba)
    lines = [
        '<?xml version="1.0" encoding="utf-8"?>',
        '<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">',
        f'  <asset><contributor><comments>{note}</comments></contributor>'
        '<unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>',
        f'  <library_effects><effect id="{name}-effect"><profile_COMMON><technique sid="common"><lambert>'
        f'<diffuse><color sid="diffuse">{color}</color></diffuse></lambert></technique></profile_COMMON></effect>'
        '</library_effects>',
        f'  <library_materials><material id="{name}-material" name="{name}">'
        f'<instance_effect url="#{name}-effect"/></material></library_materials>',
        f'  <library_geometries><geometry id="{name}-mesh" name="{name}"><mesh>',
        f'    <source id="{name}-positions"><float_array id="{name}-positions-array" count="{3 * len(positions)}">'
        + " ".join(" ".join(p) for p in positions)
        + f'</float_array><technique_common><accessor source="#{name}-positions-array" count="{len(positions)}" '
        'stride="3"><param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>'
        '</accessor></technique_common></source>',
        f'    <vertices id="{name}-vertices"><input semantic="POSITION" source="#{name}-positions"/></vertices>',
        f'    <triangles material="{name}-material" count="{len(tris)}"><input semantic="VERTEX" '
        f'source="#{name}-vertices" offset="0"/><p>' + " ".join(f"{i} {j} {k}" for i, j, k in tris) + '</p></triangles>',
        '  </mesh></geometry></library_geometries>',
        f'  <library_visual_scenes><visual_scene id="Scene" name="Scene"><node id="{name}" name="{name}" type="NODE">'
        f'<instance_geometry url="#{name}-mesh" name="{name}"><bind_material><technique_common>'
        f'<instance_material symbol="{name}-material" target="#{name}-material"/></technique_common></bind_material>'
        '</instance_geometry></node></visual_scene></library_visual_scenes>',
        '  <scene><instance_visual_scene url="#Scene"/></scene>',
        '</COLLADA>',
        '',
    ]
    with open(path, "w", newline="\n") as f:
        f.write("\n".join(lines))
    return len(positions), len(tris)


def git_blob_id(path):
    """The git blob id of a file (what `git ls-tree` lists), to check that a source file is the pinned one."""
    import hashlib

    data = open(path, "rb").read()
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def colour_label(rgba):
    r, g, b = rgba[:3]
    if max(r, g, b) - min(r, g, b) > 0.1:
        return ("red", "green", "blue")[max(range(3), key=lambda i: rgba[i])]
    level = (r + g + b) / 3
    for bound, name in ((0.95, "white"), (0.8, "light_grey"), (0.35, "grey"), (0.12, "dark_grey")):
        if level >= bound:
            return name
    return "black"


def export_by_colour(src, out_dir, stem, note):
    """Reads one source COLLADA file and writes one plain file per diffuse colour (rounded to 0.01) as
    `<stem>_<colour>.dae` in out_dir. Returns [(file name, rgba, material names, vertices, triangles)],
    largest first."""
    groups = {}
    for name, rgba, tris in read_collada(src):
        rgba = rgba or (0.5, 0.5, 0.5, 1.0)
        key = tuple(round(c, 2) for c in rgba)
        entry = groups.setdefault(key, [rgba, [], []])
        if name not in entry[1]:
            entry[1].append(name)
        entry[2].extend(tris)
    out, used = [], set()
    for rgba, names, tris in sorted(groups.values(), key=lambda e: -len(e[2])):
        label = colour_label(rgba)
        while f"{stem}_{label}" in used:
            label += "_2"
        used.add(f"{stem}_{label}")
        file = f"{stem}_{label}.dae"
        nv, nt = write_collada(f"{out_dir}/{file}", f"{stem}_{label}", rgba, tris, note)
        out.append((file, rgba, names, nv, nt))
    return out
