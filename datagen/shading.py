"""Cycles node materials from ``MaterialSpec``s (bpy; runs in a render worker).

Only nodes and sockets that exist unchanged from Blender 3.4 to 5.0 are used: texture
nodes feed colour ramps, ramps feed the colour inputs of checker/brick nodes, Math
nodes combine factors, so no Mix node (whose sockets changed) is needed.
"""

from __future__ import annotations

import bpy

from .materials import MaterialSpec, Pattern


def build_material(spec: MaterialSpec, name: str):
    """A new ``bpy.types.Material`` following ``spec``."""
    mat = bpy.data.materials.new(name)
    if getattr(mat, "node_tree", None) is None:
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = spec.roughness
    bsdf.inputs["Metallic"].default_value = spec.metallic
    links.new(bsdf.outputs[0], out.inputs["Surface"])
    vector = _coordinates(nodes, links, spec)
    noise = _noise(nodes, links, vector, spec.scale, spec.detail)
    voronoi = _voronoi(nodes, links, vector, spec.scale * 0.7)
    fine = _noise(nodes, links, vector, spec.scale * 5.0, 6.0)  # small-scale detail everywhere
    color = _pattern(nodes, links, vector, spec, noise, voronoi, fine)
    links.new(color, bsdf.inputs["Base Color"])
    bump = nodes.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = spec.bump
    links.new(fine.outputs["Fac"], bump.inputs["Height"])
    links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def _coordinates(nodes, links, spec: MaterialSpec):
    """Object-space coordinates (metres, as the mesh is in world units) shifted per material, so that
    each material samples its own part of the (3D) noise fields."""
    coords = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Location"].default_value = (spec.w, -spec.w, 0.5 * spec.w)
    links.new(coords.outputs["Object"], mapping.inputs["Vector"])
    return mapping.outputs["Vector"]


def _noise(nodes, links, vector, scale: float, detail: float):
    node = nodes.new("ShaderNodeTexNoise")
    node.noise_dimensions = "3D"
    node.inputs["Scale"].default_value = scale
    node.inputs["Detail"].default_value = detail
    links.new(vector, node.inputs["Vector"])
    return node


def _voronoi(nodes, links, vector, scale: float):
    node = nodes.new("ShaderNodeTexVoronoi")
    node.voronoi_dimensions = "3D"
    node.inputs["Scale"].default_value = scale
    links.new(vector, node.inputs["Vector"])
    return node


def _ramp(nodes, links, fac, colors, stepped: bool):
    """A colour ramp over ``colors [k, 3]`` driven by the factor output ``fac``."""
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.interpolation = "CONSTANT" if stepped else "LINEAR"
    elements = ramp.color_ramp.elements
    while len(elements) < len(colors):
        elements.new(0.5)
    for i, (element, rgb) in enumerate(zip(elements, colors)):
        element.position = (i + 0.5) / len(colors) if stepped else i / max(len(colors) - 1, 1)
        element.color = (*map(float, rgb), 1.0)
    links.new(fac, ramp.inputs["Fac"])
    return ramp.outputs["Color"]


def _combine(nodes, links, a, b, weight: float):
    """``a + weight * b`` of two factor outputs."""
    mul = nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.inputs[1].default_value = weight
    links.new(b, mul.inputs[0])
    add = nodes.new("ShaderNodeMath")
    add.operation = "ADD"
    add.use_clamp = True
    links.new(a, add.inputs[0])
    links.new(mul.outputs[0], add.inputs[1])
    return add.outputs[0]


def _pattern(nodes, links, vector, spec: MaterialSpec, noise, voronoi, fine):
    """The base-colour output for ``spec.pattern``; every factor carries the ``fine`` noise."""
    c = spec.colors
    detailed = _combine(nodes, links, noise.outputs["Fac"], fine.outputs["Fac"], 0.35)
    mixed = _combine(nodes, links, detailed, voronoi.outputs["Distance"], 0.4)
    if spec.pattern in (Pattern.NOISE, Pattern.VORONOI):
        fac = mixed if spec.pattern == Pattern.NOISE else _combine(
            nodes, links, voronoi.outputs["Distance"], detailed, 0.3)
        return _ramp(nodes, links, fac, c, spec.stepped)
    if spec.pattern in (Pattern.CHECKER, Pattern.BRICK):
        kind = "ShaderNodeTexChecker" if spec.pattern == Pattern.CHECKER else "ShaderNodeTexBrick"
        node = nodes.new(kind)
        node.inputs["Scale"].default_value = spec.scale * (0.5 if spec.pattern == Pattern.CHECKER else 0.25)
        links.new(vector, node.inputs["Vector"])
        links.new(_ramp(nodes, links, mixed, c[:2], False), node.inputs["Color1"])
        links.new(_ramp(nodes, links, detailed, c[2:], False), node.inputs["Color2"])
        if spec.pattern == Pattern.BRICK:
            node.inputs["Mortar"].default_value = (*map(float, c[0] * 0.5 + 0.4), 1.0)
        return node.outputs["Color"]
    node = nodes.new("ShaderNodeTexWave" if spec.pattern == Pattern.WAVE else "ShaderNodeTexMagic")
    node.inputs["Scale"].default_value = spec.scale * 0.5
    node.inputs["Distortion"].default_value = 4.0
    links.new(vector, node.inputs["Vector"])
    fac = _combine(nodes, links, node.outputs["Fac"], detailed, 0.5)
    return _ramp(nodes, links, fac, c, spec.stepped)
