"""How a Gaussians object is drawn: a geometry-nodes modifier and a material, built in code.

Each kept point instances an icosphere of radius 1, rotated by the point's ``rotation``
and scaled by ``scale × Sigma`` (the sphere is the Sigma-σ ellipsoid). ``Density`` keeps a
random fraction of the points (level of detail for millions of splats).

The material shades each instance as an emissive, transparent splat with
``alpha = opacity · exp(−½ Sigma² d²)``, where ``d`` is the closest distance of the camera
ray to the centre in the instance's own (unit-sphere) coordinates: the largest value of
the Gaussian along the ray, which is what the projected 2D Gaussian of 3DGS evaluates.
Back faces are transparent so each splat is counted once (a camera inside a splat does not
see it). Cycles is checked against core's rasterizer (tests/addon/test_render_gaussians.py);
Eevee uses the same nodes (dithered transparency) but is untested here: it needs a GPU.
"""

from __future__ import annotations

import bpy

GROUP = "Tessera Gaussians"
MATERIAL = "Tessera Gaussian"
SIGMA_ATTR = "tessera_sigma"  # per-instance copy of the modifier's Sigma, read by the material
VERSION = 1
DENSE = 500_000  # above this many splats, the default density keeps about this many
TRANSPARENT_BOUNCES = 256  # Cycles stops at this many surfaces per path: two per splat crossed


def _link(tree, a, b):
    tree.links.new(a, b)


def _node(tree, kind: str, x: float, y: float, **settings):
    n = tree.nodes.new(kind)
    n.location = (x, y)
    for k, v in settings.items():
        setattr(n, k, v)
    return n


def _enabled(sockets):
    """The one enabled socket among same-named ones (nodes with a data-type switch)."""
    return next(s for s in sockets if s.enabled)


def _interface(tree) -> None:
    io = tree.interface
    io.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    d = io.new_socket("Density", in_out="INPUT", socket_type="NodeSocketFloat")
    d.default_value, d.min_value, d.max_value = 1.0, 0.0, 1.0
    d.description = "Fraction of the splats shown (random, stable)"
    s = io.new_socket("Sigma", in_out="INPUT", socket_type="NodeSocketFloat")
    s.default_value, s.min_value, s.max_value = 3.0, 0.5, 5.0
    s.description = "Instance radius in standard deviations"
    io.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")


def _build_group(tree, material) -> None:
    _interface(tree)
    gi = _node(tree, "NodeGroupInput", -900, 0)
    go = _node(tree, "NodeGroupOutput", 500, 0)
    ico = _node(tree, "GeometryNodeMeshIcoSphere", -700, -300)
    ico.inputs["Radius"].default_value, ico.inputs["Subdivisions"].default_value = 1.0, 2
    mat = _node(tree, "GeometryNodeSetMaterial", -500, -300)
    mat.inputs["Material"].default_value = material
    keep = _node(tree, "FunctionNodeRandomValue", -700, 200, data_type="BOOLEAN")
    rot = _node(tree, "GeometryNodeInputNamedAttribute", -700, -100, data_type="QUATERNION")
    rot.inputs["Name"].default_value = "rotation"
    scale = _node(tree, "GeometryNodeInputNamedAttribute", -900, -500, data_type="FLOAT_VECTOR")
    scale.inputs["Name"].default_value = "scale"
    size = _node(tree, "ShaderNodeVectorMath", -500, -500, operation="SCALE")
    inst = _node(tree, "GeometryNodeInstanceOnPoints", -200, 0)
    store = _node(tree, "GeometryNodeStoreNamedAttribute", 200, 0, data_type="FLOAT", domain="INSTANCE")
    store.inputs["Name"].default_value = SIGMA_ATTR
    links = [
        (gi.outputs["Density"], keep.inputs["Probability"]),
        (ico.outputs["Mesh"], mat.inputs["Geometry"]),
        (scale.outputs["Attribute"], size.inputs[0]),
        (gi.outputs["Sigma"], size.inputs["Scale"]),
        (gi.outputs["Geometry"], inst.inputs["Points"]),
        (_enabled(keep.outputs), inst.inputs["Selection"]),
        (mat.outputs["Geometry"], inst.inputs["Instance"]),
        (rot.outputs["Attribute"], inst.inputs["Rotation"]),
        (size.outputs["Vector"], inst.inputs["Scale"]),
        (inst.outputs["Instances"], store.inputs["Geometry"]),
        (gi.outputs["Sigma"], store.inputs["Value"]),
        (store.outputs["Geometry"], go.inputs["Geometry"]),
    ]
    for a, b in links:
        _link(tree, a, b)


def _math(tree, op: str, a, b, x: float, y: float):
    n = _node(tree, "ShaderNodeMath", x, y, operation=op)
    for i, v in enumerate((a, b)):
        if isinstance(v, float):
            n.inputs[i].default_value = v
        elif v is not None:
            _link(tree, v, n.inputs[i])
    return n.outputs["Value"]


def _vmath(tree, op: str, a, b, x: float, y: float, out="Vector"):
    n = _node(tree, "ShaderNodeVectorMath", x, y, operation=op)
    _link(tree, a, n.inputs[0])
    if b is not None:
        _link(tree, b, n.inputs[1])
    return n.outputs[out]


def _falloff(tree):
    """``exp(−½ σ² d²)`` with ``d`` the ray's closest distance to the unit-sphere centre."""
    p = _node(tree, "ShaderNodeTexCoord", -1400, 0).outputs["Object"]
    geo = _node(tree, "ShaderNodeNewGeometry", -1400, -300)
    to_obj = _node(tree, "ShaderNodeVectorTransform", -1200, -300, vector_type="VECTOR",
                   convert_from="WORLD", convert_to="OBJECT")
    _link(tree, geo.outputs["Incoming"], to_obj.inputs["Vector"])
    ray = _vmath(tree, "NORMALIZE", to_obj.outputs["Vector"], None, -1000, -300)
    along = _vmath(tree, "DOT_PRODUCT", p, ray, -800, -200, out="Value")
    d2 = _math(tree, "SUBTRACT", _vmath(tree, "DOT_PRODUCT", p, p, -800, 0, out="Value"),
               _math(tree, "MULTIPLY", along, along, -600, -200), -400, 0)
    d2 = _math(tree, "MAXIMUM", d2, 0.0, -200, 0)
    sigma = _node(tree, "ShaderNodeAttribute", -600, 300, attribute_type="INSTANCER",
                  attribute_name=SIGMA_ATTR)
    s2 = _math(tree, "MULTIPLY", sigma.outputs["Fac"], sigma.outputs["Fac"], -400, 300)
    expo = _math(tree, "MULTIPLY", _math(tree, "MULTIPLY", s2, d2, -200, 200), -0.5, 0, 200)
    return _math(tree, "EXPONENT", expo, None, 200, 200), geo.outputs["Backfacing"]


def _build_material(mat) -> None:
    if mat.node_tree is None:  # Blender < 5.0 creates materials without nodes
        mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    gauss, back = _falloff(tree)
    opacity = _node(tree, "ShaderNodeAttribute", 200, 500, attribute_type="INSTANCER",
                    attribute_name="opacity")
    front = _math(tree, "SUBTRACT", 1.0, back, 200, -100)
    alpha = _math(tree, "MULTIPLY", _math(tree, "MULTIPLY", gauss, opacity.outputs["Fac"], 400, 300),
                  front, 600, 200)
    color = _node(tree, "ShaderNodeAttribute", 400, -300, attribute_type="INSTANCER", attribute_name="color")
    emit = _node(tree, "ShaderNodeEmission", 700, -300)
    _link(tree, color.outputs["Color"], emit.inputs["Color"])
    clear = _node(tree, "ShaderNodeBsdfTransparent", 700, -100)
    mix = _node(tree, "ShaderNodeMixShader", 900, 0)
    _link(tree, alpha, mix.inputs["Fac"])
    _link(tree, clear.outputs[0], mix.inputs[1])
    _link(tree, emit.outputs[0], mix.inputs[2])
    out = _node(tree, "ShaderNodeOutputMaterial", 1100, 0)
    _link(tree, mix.outputs[0], out.inputs["Surface"])
    mat.use_backface_culling = True
    if hasattr(mat, "surface_render_method"):  # Eevee (4.2+)
        mat.surface_render_method = "DITHERED"


def gaussian_material() -> bpy.types.Material:
    """The shared splat material (created on first use, rebuilt if from an older version)."""
    mat = bpy.data.materials.get(MATERIAL)
    if mat is None or mat.get("tessera_version") != VERSION:
        mat = mat or bpy.data.materials.new(MATERIAL)
        _build_material(mat)
        mat["tessera_version"] = VERSION
    return mat


def gaussian_node_group() -> bpy.types.NodeTree:
    """The shared geometry-nodes group (created on first use, rebuilt if from an older version)."""
    tree = bpy.data.node_groups.get(GROUP)
    if tree is None or tree.get("tessera_version") != VERSION:
        if tree is not None:
            tree.name = GROUP + " (old)"
        tree = bpy.data.node_groups.new(GROUP, "GeometryNodeTree")
        _build_group(tree, gaussian_material())
        tree["tessera_version"] = VERSION
        if hasattr(tree, "is_modifier"):
            tree.is_modifier = True
    return tree


def default_density(n: int) -> float:
    return 1.0 if n <= DENSE else DENSE / n


def add_display(obj, n: int) -> None:
    """Add the splat modifier to ``obj`` (``n`` splats) and its material slot."""
    mod = obj.modifiers.new(GROUP, "NODES")
    mod.node_group = gaussian_node_group()
    for item in mod.node_group.interface.items_tree:
        if getattr(item, "in_out", None) == "INPUT" and item.name == "Density":
            mod[item.identifier] = default_density(n)
    obj.data.materials.append(gaussian_material())


def prepare_scene(scene) -> str | None:
    """Raise Cycles' transparent-bounce limit so that deep stacks of splats are not cut off.

    Returns what was changed (for a report), or None.
    """
    cycles = getattr(scene, "cycles", None)
    if cycles is None or cycles.transparent_max_bounces >= TRANSPARENT_BOUNCES:
        return None
    old, cycles.transparent_max_bounces = cycles.transparent_max_bounces, TRANSPARENT_BOUNCES
    return f"Cycles transparent bounces raised from {old} to {TRANSPARENT_BOUNCES} for the splats"
