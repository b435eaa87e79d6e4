"""Real-time viewport preview of Gaussians objects: sorted screen-space Gaussians on the GPU.

Each splat is a quad over the box where its α can reach 1/255, drawn by a GLSL shader of
our own that does per vertex what ``core.splat.project`` does (Σ_2D = J W Σ Wᵀ Jᵀ + 0.3·I,
the Jacobian at the view-space mean with x/z, y/z clamped to 1.3× the field of view) and
per fragment what ``core.splat.composite`` does (α = min(0.99, o·exp(−½ dᵀ Σ_2D⁻¹ d)),
dropped below 1/255), alpha-blended back to front over the scene (depth-tested, not
depth-written). Buffers (``core.preview``):

- a float texture of 3 texels a splat (mean, opacity, Σ), built once per object and again
  when its mesh changes (a depsgraph handler drops the cache on a geometry update);
- a colour texture (SH of the chosen degree along the view) and the quads' index buffer in
  depth order, rebuilt when the view moves — in the viewport the sort and the SH colours
  run on a worker thread while the last order is drawn, then swap in (a redraw is asked).

Per object (``Object.tessera_preview``): on/off (on at import; the geometry-nodes display
is then hidden in the viewport, kept for renders), SH degree 0–3, a density (the fraction
of splats drawn, for huge files) and a splat-size factor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import gpu
import numpy as np

from ..core import preview as core_preview
from ..core.gaussians import Gaussians
from . import display

NEAR = 0.01  # the rasterizer's near plane (camera units)

_VERTEX = """
ivec2 texel(int k) { return ivec2(k % TEXTURE_WIDTH, k / TEXTURE_WIDTH); }

void cull() { gl_Position = vec4(0.0, 0.0, 2.0, 1.0); conic = vec3(0.0); rgba = vec4(0.0); d = vec2(0.0); }

void main() {
  int i = gl_VertexID / 4;
  vec4 t0 = texelFetch(splats, texel(3 * i), 0);
  vec4 t1 = texelFetch(splats, texel(3 * i + 1), 0);
  vec4 t2 = texelFetch(splats, texel(3 * i + 2), 0);
  vec4 pv = view_from_object * vec4(t0.xyz, 1.0);
  vec3 p = vec3(pv.x, -pv.y, -pv.z);  /* OpenCV camera: x right, y down, z forward */
  mat3 flip = mat3(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
  mat3 W = flip * mat3(view_from_object);
  mat3 S = mat3(t1.x, t1.y, t1.z, t1.y, t2.x, t2.y, t1.z, t2.y, t2.z);
  mat3 C = W * S * transpose(W);
  float fx = intr.x, fy = intr.y, cx = intr.z, cy = intr.w;
  vec2 uv;
  mat3x2 J;
  if (viewport.z > 0.5) {
    if (p.z <= NEAR) { cull(); return; }
    float lx = 0.15 * viewport.x / fx, ly = 0.15 * viewport.y / fy;  /* 0.3 × tan(fov / 2) */
    float tx = p.z * clamp(p.x / p.z, -(cx / fx + lx), (viewport.x - cx) / fx + lx);
    float ty = p.z * clamp(p.y / p.z, -(cy / fy + ly), (viewport.y - cy) / fy + ly);
    J = mat3x2(fx / p.z, 0.0, 0.0, fy / p.z, -fx * tx / (p.z * p.z), -fy * ty / (p.z * p.z));
    uv = vec2(fx * p.x / p.z + cx, fy * p.y / p.z + cy);
  } else {
    J = mat3x2(fx, 0.0, 0.0, fy, 0.0, 0.0);
    uv = vec2(fx * p.x + cx, fy * p.y + cy);
  }
  mat2 cov = J * C * transpose(J) + mat2(0.3, 0.0, 0.0, 0.3);
  float a = cov[0][0], b = cov[0][1], c = cov[1][1];
  float det = a * c - b * b;
  float o = t0.w;
  if (det <= 0.0 || o * 255.0 <= 1.0) { cull(); return; }
  /* α ≥ 1/255 needs dᵀΣ⁻¹d ≤ 2 ln(255 o): the quad covers that box, and at least 3σ */
  float k = max(3.0, sqrt(2.0 * log(255.0 * o)));
  d = corner * ceil(k * sqrt(vec2(a, c)));
  conic = vec3(c / det, -b / det, a / det);
  vec3 rgb = texelFetch(colors, texel(i), 0).rgb;
  if (viewport.w > 0.5) {  /* an sRGB framebuffer (the viewport's) takes linear colour */
    rgb = mix(rgb / 12.92, pow((rgb + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), rgb));
  }
  rgba = vec4(rgb, o);
  vec2 pix = uv + d;
  float clip_w = dot(proj_w, pv);  /* the projection's last two rows: depth for the depth test */
  gl_Position = vec4((2.0 * pix.x / viewport.x - 1.0) * clip_w, (1.0 - 2.0 * pix.y / viewport.y) * clip_w,
                     dot(proj_z, pv), clip_w);
}
"""

_FRAGMENT = """
void main() {
  float power = -0.5 * (conic.x * d.x * d.x + conic.z * d.y * d.y) - conic.y * d.x * d.y;
  if (power > 0.0) discard;
  float alpha = min(0.99, rgba.a * exp(power));
  if (alpha < 1.0 / 255.0) discard;
  FragColor = vec4(rgba.rgb, alpha);
}
"""

_shader = None


def shader() -> gpu.types.GPUShader:
    """The splat shader, compiled once per session."""
    global _shader
    if _shader is None:
        info = gpu.types.GPUShaderCreateInfo()
        info.define("TEXTURE_WIDTH", str(core_preview.TEXTURE_WIDTH))
        info.define("NEAR", repr(NEAR))
        info.push_constant("MAT4", "view_from_object")
        info.push_constant("VEC4", "intr")  # fx, fy, cx, cy (pixels, top-left origin, y down)
        info.push_constant("VEC4", "viewport")  # width, height, perspective (1/0), sRGB target (1/0)
        info.push_constant("VEC4", "proj_z")  # rows 2 and 3 of the OpenGL projection
        info.push_constant("VEC4", "proj_w")  # (128 bytes of push constants in all)
        info.sampler(0, "FLOAT_2D", "splats")
        info.sampler(1, "FLOAT_2D", "colors")
        info.vertex_in(0, "VEC2", "corner")
        iface = gpu.types.GPUStageInterfaceInfo("tessera_splat_iface")
        iface.smooth("VEC2", "d")  # pixel offset from the projected mean (x right, y down)
        iface.flat("VEC3", "conic")
        iface.flat("VEC4", "rgba")
        info.vertex_out(iface)
        info.fragment_out(0, "VEC4", "FragColor")
        info.vertex_source(_VERTEX)
        info.fragment_source(_FRAGMENT)
        _shader = gpu.shader.create_from_info(info)
    return _shader


def _texture(rows: np.ndarray) -> gpu.types.GPUTexture:
    h, w, _ = rows.shape
    flat = np.ascontiguousarray(rows, np.float32).ravel()
    return gpu.types.GPUTexture((w, h), format="RGBA32F", data=gpu.types.Buffer("FLOAT", flat.size, flat))


def _corners(n: int) -> gpu.types.GPUVertBuf:
    fmt = gpu.types.GPUVertFormat()
    fmt.attr_add(id="corner", comp_type="F32", len=2, fetch_mode="FLOAT")
    buf = gpu.types.GPUVertBuf(fmt, 4 * n)
    buf.attr_fill("corner", np.tile(np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float32), (n, 1)))
    return buf


@dataclass
class GpuSplats:
    """One object's GPU buffers and the view they were last sorted for."""

    g: Gaussians  # the drawn splats (object space), after the density subsample
    splats: gpu.types.GPUTexture
    corners: gpu.types.GPUVertBuf
    key: tuple  # what the buffers were built from (mesh, count, density, size)
    colors: gpu.types.GPUTexture | None = None
    batch: gpu.types.GPUBatch | None = None
    sorted_for: np.ndarray | None = None  # view_from_object [4, 4] of the current order
    colored_for: tuple | None = None  # (eye, degree) of the current colours
    pending: tuple | None = None  # (view, colour key, Future) of a sort running off the UI thread
    stats: dict = field(default_factory=dict)

    @classmethod
    def build(cls, g: Gaussians, key: tuple, density: float, size: float) -> "GpuSplats":
        if density < 1:
            g = g.subset(core_preview.subsample(len(g), density))
        return cls(g, _texture(core_preview.pack_static(g, size)), _corners(len(g)), key)

    def update_view(self, view_from_object: np.ndarray, degree: int, wait: bool = True) -> bool:
        """Bring the colours (SH > 0) and the depth order up to this view. ``wait``: now, on
        this thread (offscreen draws, the first frame); else the numpy work — sort, SH —
        goes to a worker thread while the last order is drawn, and the GPU buffers are swapped
        in on a later draw (``_redraw_when_done`` asks for it). True when up to date."""
        degree = min(degree, self.g.sh_degree)
        eye = core_preview.camera_center(view_from_object)
        want = (tuple(np.round(eye, 6)) if degree > 0 else None, degree)
        V = np.array(view_from_object)
        self._take_pending()
        current = self.batch is not None and np.array_equal(self.sorted_for, V) and self.colored_for == want
        if current:
            return True
        if wait or self.batch is None:
            self._apply(V, want, *_view_work(self.g, V, eye, degree, self.colored_for != want))
            return True
        if self.pending is None:
            self.pending = (V, want, _worker().submit(_view_work, self.g, V, eye, degree, self.colored_for != want))
            _redraw_when_done(self.pending[2])
        return False

    def _take_pending(self) -> None:
        if self.pending is not None and self.pending[2].done():
            V, want, future = self.pending
            self.pending = None
            self._apply(V, want, *future.result())

    def _apply(self, V: np.ndarray, want: tuple, tris: np.ndarray, colors: np.ndarray | None) -> None:
        """GPU side (this thread): the index buffer of ``tris`` and the colour texture."""
        if colors is not None:
            self.colors, self.colored_for = _texture(colors), want
        elem = gpu.types.GPUIndexBuf(type="TRIS", seq=tris)
        self.batch = gpu.types.GPUBatch(type="TRIS", buf=self.corners, elem=elem)
        self.sorted_for = V

    def draw(self, view_from_object: np.ndarray, projection: np.ndarray, width: int, height: int,
             degree: int, srgb_target: bool = False, wait: bool = True) -> None:
        """Draw into the bound framebuffer (``width × height``) from an OpenGL view; colours
        are converted to linear for an sRGB framebuffer (``srgb_target``, the viewport's);
        ``wait`` False: re-sorting off this thread (``update_view``)."""
        if len(self.g) == 0:
            return
        self.update_view(view_from_object, degree, wait)
        intr, perspective = core_preview.intrinsics_from_projection(projection, width, height)
        sh = shader()
        sh.bind()
        sh.uniform_float("view_from_object", _gl(view_from_object))
        sh.uniform_float("intr", tuple(float(v) for v in intr))
        sh.uniform_float("viewport", (float(width), float(height), float(perspective), float(srgb_target)))
        sh.uniform_float("proj_z", tuple(float(v) for v in projection[2]))
        sh.uniform_float("proj_w", tuple(float(v) for v in projection[3]))
        sh.uniform_sampler("splats", self.splats)
        sh.uniform_sampler("colors", self.colors)
        gpu.state.blend_set("ALPHA")
        gpu.state.depth_mask_set(False)
        self.batch.draw(sh)
        gpu.state.blend_set("NONE")


def _view_work(g: Gaussians, V: np.ndarray, eye: np.ndarray, degree: int, recolor: bool):
    """(triangles [2N, 3] in depth order, colour texels or None): numpy only, any thread."""
    tris = core_preview.quad_indices(core_preview.depth_order(g.means, V))
    return tris, core_preview.view_colors(g, eye, degree) if recolor else None


_pool = None


def _worker():
    global _pool
    if _pool is None:
        from concurrent.futures import ThreadPoolExecutor

        _pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tessera-sort")
    return _pool


def _redraw_when_done(future) -> None:
    """Redraw the 3D views once ``future`` (a sort off the UI thread) is done: a timer on the
    main thread polls it (bpy is not to be called from the worker)."""
    def check():
        if not future.done():
            return 0.02
        for window in getattr(bpy.context.window_manager, "windows", ()):
            for area in window.screen.areas:
                if area.type == "VIEW_3D":
                    area.tag_redraw()
        return None

    bpy.app.timers.register(check, first_interval=0.02)


def _gl(m: np.ndarray):
    """A numpy 4×4 as the nested sequence ``uniform_float`` reads as a column-major mat4."""
    from mathutils import Matrix

    return Matrix(np.asarray(m, np.float64).tolist())


# --------------------------------------------------------------------- per-object cache

_cache: dict[str, GpuSplats] = {}


def settings(obj):
    return obj.tessera_preview


def gpu_splats(obj) -> GpuSplats:
    """The object's buffers, (re)built when its mesh, count, density or size changed."""
    from .gaussians_object import gaussians_from_object  # (gaussians_object enables the preview)

    s = settings(obj)
    key = (obj.data.name, len(obj.data.vertices), round(s.density, 6), round(s.size, 6))
    entry = _cache.get(obj.name)
    if entry is None or entry.key != key:
        entry = _cache[obj.name] = GpuSplats.build(gaussians_from_object(obj), key, s.density, s.size)
    return entry


def forget(obj=None) -> None:
    """Drop one object's buffers (all with no argument)."""
    if obj is None:
        _cache.clear()
    else:
        _cache.pop(obj.name, None)


def draw_object(obj, view_from_world: np.ndarray, projection: np.ndarray, width: int, height: int,
                srgb_target: bool = False, wait: bool = True) -> None:
    """Draw ``obj``'s splats with the current framebuffer bound (viewport or offscreen)."""
    view_from_object = np.asarray(view_from_world, np.float64) @ np.array(obj.matrix_world)
    gpu_splats(obj).draw(view_from_object, np.asarray(projection, np.float64), width, height,
                         settings(obj).sh_degree, srgb_target, wait)


def draw_offscreen(obj, view_from_world: np.ndarray, projection: np.ndarray, width: int, height: int
                   ) -> np.ndarray:
    """``[H, W, 4]`` float RGBA (top row first, black transparent background) of ``obj``'s
    preview from an OpenGL view: what the viewport shows, for tests and benchmarks."""
    off = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    try:
        with off.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set("LESS_EQUAL")
            draw_object(obj, view_from_world, projection, width, height)
            gpu.state.depth_test_set("NONE")
            buf = fb.read_color(0, 0, width, height, 4, 0, "FLOAT")
            buf.dimensions = width * height * 4
            img = np.array(buf, np.float32).reshape(height, width, 4)
    finally:
        off.free()
    return img[::-1]  # OpenGL rows start at the bottom


# --------------------------------------------------------------------- viewport hooks

_handle = None


def _draw_viewport() -> None:
    from .gaussians_object import is_gaussians_object

    context = bpy.context
    region, rv3d = context.region, context.region_data
    if region is None or rv3d is None:
        return
    view, proj = np.array(rv3d.view_matrix), np.array(rv3d.window_matrix)
    gpu.state.depth_test_set("LESS_EQUAL")
    for obj in context.visible_objects:
        if is_gaussians_object(obj) and settings(obj).enabled:
            draw_object(obj, view, proj, region.width, region.height, srgb_target=True, wait=False)
    gpu.state.depth_test_set("NONE")
    gpu.state.depth_mask_set(True)


@bpy.app.handlers.persistent
def _on_depsgraph(scene, depsgraph) -> None:
    for update in depsgraph.updates:
        if update.is_updated_geometry and isinstance(update.id, bpy.types.Object):
            forget(update.id.original)


def _toggled(self, context) -> None:
    obj = self.id_data
    mod = obj.modifiers.get(display.GROUP)
    if mod is not None:
        mod.show_viewport = not self.enabled  # the preview replaces the instanced display
    forget(obj)
    for area in getattr(context.screen, "areas", ()):
        if area.type == "VIEW_3D":
            area.tag_redraw()


class TESSERA_PG_preview(bpy.types.PropertyGroup):
    enabled: bpy.props.BoolProperty(name="Preview", description="Draw the splats sorted in the viewport",
                                    default=False, update=_toggled)
    sh_degree: bpy.props.IntProperty(name="SH Degree", description="View-dependent colour bands in the preview",
                                     default=0, min=0, max=3)
    density: bpy.props.FloatProperty(name="Density", description="Fraction of the splats drawn (for huge files)",
                                     default=1.0, min=0.001, max=1.0, subtype="FACTOR")
    size: bpy.props.FloatProperty(name="Splat Size", description="Scale of every splat in the preview",
                                  default=1.0, min=0.05, max=5.0)


def enable(obj, sh_degree: int | None = None) -> None:
    """Turn the preview on for ``obj`` (import does, with the file's SH degree capped at 1)."""
    s = settings(obj)
    if sh_degree is not None:
        s.sh_degree = sh_degree
    s.enabled = True


def register() -> None:
    global _handle
    bpy.types.Object.tessera_preview = bpy.props.PointerProperty(type=TESSERA_PG_preview)
    bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph)
    if not bpy.app.background:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_viewport, (), "WINDOW", "POST_VIEW")


def unregister() -> None:
    global _handle, _shader, _pool
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    if _on_depsgraph in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_on_depsgraph)
    forget()
    _shader = None  # GPU objects must not outlive Blender's GPU context (freed at exit)
    if _pool is not None:
        _pool.shutdown(wait=True)
        _pool = None
    del bpy.types.Object.tessera_preview
