"""``ek.TileEditor``: shape a tile by hand in JupyterLab, and it stays a tile.

    editor = ek.TileEditor("442")      # shown as a widget in a notebook
    editor.drag(3, (1.2, -0.3))         # what a mouse drag of handle 3 does
    editor.undo()
    editor.save("runs/my_tile")         # a run folder: ek.load_run reads it

The widget is an anywidget (its front end ``editor.js`` draws two SVG panels, the tile
with its handles and the tiling, and sends the dragged handle's target to the kernel)
inside an ipywidgets box with the controls.  Why anywidget: the view is one small ES
module shipped with the package, no JupyterLab extension to build or enable, and the
same widget runs in JupyterLab, Notebook 7, VS Code and Colab; the browser draws the
tiling itself (one ``<use>`` per copy), so a drag update sends only vertex positions and
copy maps (kilobytes) and the redraw costs the kernel nothing.  ipympl and bqplot would
redraw through matplotlib or a plotting model on every update, ipycanvas would send
pixels or drawing commands from Python.

Every state the editor shows passed :func:`~escherkit.check_tile` (the fit changes the
state only to tiles with a float64 margin, and the check runs on each one before it is
drawn; if one ever failed, the last valid state stays).  In a saved or exported notebook
the widget's last state stays as a picture: a hidden ipywidgets Image in the box holds a
PNG of it, refreshed after each cell and at the end of each mouse drag, which the report
runner (:mod:`escherkit.experiments.reports`) shows in place of the widget.
"""

from __future__ import annotations

import base64
import io
import math
from pathlib import Path

import numpy as np

from .._optional import require
from ..groups import GroupSpec, group_names
from ..pictures.export import save_png, save_stl, save_tiling_svg
from ..pictures.tiling import (
    COLOURINGS,
    copy_colours,
    default_extent,
    plot_tile,
    plot_tiling,
    rings_to_cover,
    tiling_image,
)
from ..tile.checks import check_tile, tile_copies
from .shaping import DragResult, ShapeState, TileShaper, save_run, serial, shaper_from_run

__all__ = ["TileEditor"]

ESM = Path(__file__).with_name("editor.js")
#: Resolutions offered by the widget's menu.
RESOLUTIONS = (4, 6, 8, 12, 16, 24, 32)
#: Steps of the fit per mouse-move update (the end of a drag runs it to convergence).
LIVE_STEPS = 3
#: Steps of a scripted drag and of the end of a mouse drag.
FULL_STEPS = 40
#: Most copies in the live tiling panel.
MAX_VIEW_COPIES = 400
#: Pairing colours (matplotlib's tab10, as :func:`escherkit.plot_tile`).
TAB10 = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
         "#7f7f7f", "#bcbd22", "#17becf")
INK = "#26242b"


def _hex(rgb) -> list[str]:
    """``#rrggbb`` of each row of ``rgb`` (K, 3) in [0, 1] (a palette has few colours:
    each is formatted once)."""
    q = np.round(255 * np.clip(np.asarray(rgb, dtype=np.float64)[:, :3], 0, 1)).astype(int)
    uniq, inv = np.unique(q, axis=0, return_inverse=True)
    names = [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in uniq]
    return [names[i] for i in inv.ravel()]


class TileEditor:
    """A tile of ``group`` that the user shapes by dragging handles, always a valid tile.

    Parameters
    ----------
    group : str or GroupSpec
        Any of ``ek.group_names()`` (all 24 variants; a deformed group keeps its lattice).
    resolution : int
        Mesh resolution (3 to 64; 16 by default, fast enough to feel live).
    per_side, interior : int
        Handles along each side besides the corners, and at interior vertices.
    lattice : bool
        Let a drag move the lattice map too, where the group has one.
    colouring : {"proper", "orientation", "random", "none"}
        Of the tiling panel (:func:`escherkit.pictures.tiling.copy_colours`).
    show_mesh : bool
        Draw the triangles in the tile panel.
    folder : str or Path
        Default path of the widget's load / save / export buttons.
    size : int
        Pixels of each panel.

    Scripting: :attr:`handles` ((K, 2) positions), :meth:`drag`, :attr:`mesh`,
    :attr:`V`, :attr:`group` (the possibly deformed group), :meth:`undo`, :meth:`reset`,
    :meth:`save`, :meth:`load`, :meth:`export_svg` / :meth:`export_png` /
    :meth:`export_stl`; :attr:`status` is the status line, :attr:`report` the check of the
    shown tile.  :attr:`widget` is the ipywidgets box (built when first shown).
    """

    def __init__(self, group: GroupSpec | str = "442", resolution: int = 16, per_side: int = 2,
                 interior: int = 0, lattice: bool = True, colouring: str = "proper",
                 show_mesh: bool = True, folder="runs/editor", size: int = 360):
        if colouring not in COLOURINGS:
            raise ValueError(f"colouring: expected one of {COLOURINGS}, got {colouring!r}")
        if isinstance(size, bool) or not isinstance(size, int) or not 120 <= size <= 2000:
            raise ValueError(f"size: expected an int in [120, 2000] pixels, got {size!r}")
        self.colouring, self.show_mesh, self.size = colouring, bool(show_mesh), size
        self.folder = str(folder)
        self._options = {"per_side": per_side, "interior": interior, "lattice": lattice}
        self.shaper = TileShaper(group, resolution, **self._options)
        self.phi = 0.0
        self._undo: list[tuple[TileShaper, ShapeState]] = []
        self._anchor = None
        self._view_box = None
        self.version = 0
        self.status = f"group {self.shaper.base.name}: drag a handle"
        self.report = None
        self._w = None
        self._snapshot_dirty = True
        self._show(self.shaper.state)

    # ----------------------------------------------------------------- scripting
    @property
    def handles(self) -> np.ndarray:
        """(K, 2) positions of the handles on the shown tile."""
        return self.shaper.handles

    @property
    def handle_info(self):
        """What each handle is (:class:`~escherkit.studio.shaping.Handle`)."""
        return self.shaper.handle_info

    @property
    def mesh(self):
        return self.shaper.mesh

    @property
    def V(self) -> np.ndarray:
        """(n, 2) the shown tile, in the frame of :attr:`group`."""
        return np.array(self.shaper.state.V)

    @property
    def group(self):
        """The group the tile tiles: the chosen one, deformed by the lattice map."""
        return self.shaper.group

    @property
    def state(self) -> ShapeState:
        return self.shaper.state

    def _push(self):
        self._undo.append((self.shaper, self.shaper.state))
        del self._undo[:-200]

    def drag(self, k: int, target) -> DragResult:
        """Drag handle ``k`` to ``target`` (x, y) as a mouse drag does, and return when the
        tile has followed (a fit to convergence).  A target no valid tile reaches stops at
        the closest valid tile; :attr:`status` says so."""
        self.shaper.handle_index(k)
        self._push()
        res = self.shaper.drag(k, target, steps=FULL_STEPS)
        self._after(res)
        return res

    def undo(self) -> bool:
        """Go back to the state before the last drag, reset, load or change of group or
        mesh (exactly: the same parameters and tile).  False when there is nothing to
        undo."""
        if not self._undo:
            self._say("nothing to undo")
            return False
        shaper, state = self._undo.pop()
        changed = shaper is not self.shaper
        self.shaper = shaper
        shaper.state = state
        self._view_box = None if changed else self._view_box
        self._show(state, mesh_changed=changed)
        self._say(f"undone ({len(self._undo)} more to undo)")
        return True

    def reset(self) -> None:
        """Back to the group's basic tile (undoable)."""
        self._push()
        self.shaper.state = self.shaper.make_state(np.zeros(self.mesh.n_edges))
        self._view_box = None
        self._show(self.shaper.state)
        self._say(f"group {self.shaper.base.name}: reset to its basic tile")

    def set_group(self, group: GroupSpec | str, resolution: int | None = None) -> None:
        """Start from the basic tile of another group (or mesh resolution); undoable."""
        shaper = TileShaper(group, self.shaper.resolution if resolution is None
                            else resolution, **self._options)
        self._push()
        self.shaper = shaper
        self._view_box = None
        self._show(shaper.state, mesh_changed=True)
        self._say(f"group {shaper.base.name}, mesh {shaper.resolution}: drag a handle")

    def set_resolution(self, resolution: int) -> None:
        """Start again on a mesh of another resolution (undoable)."""
        self.set_group(self.shaper.base.name, resolution)

    def save(self, run_dir=None, overwrite: bool = False, tiling_size: int = 1024) -> Path:
        """Write the tile as a run folder (``ek.load_run`` reads it; ``tile.png``,
        ``tiling.png`` (``tiling_size`` pixels), ``tiling.svg``, ``mesh.obj``,
        ``params.pt`` as any run)."""
        run_dir = Path(self.folder if run_dir is None else run_dir)
        save_run(self.shaper, run_dir, overwrite=overwrite, phi=self.phi,
                 tiling_size=tiling_size)
        self._say(f"saved the tile as the run folder {run_dir}")
        return run_dir

    def load(self, run_dir=None) -> None:
        """Take the tile of a run folder (undoable); a folder that is not an escherkit run
        is refused with the reason (ValueError / FileNotFoundError)."""
        run_dir = Path(self.folder if run_dir is None else run_dir)
        shaper, phi = shaper_from_run(run_dir, self._options["per_side"],
                                      self._options["interior"])
        self._push()
        self.shaper, self.phi = shaper, phi
        self._view_box = None
        self._show(shaper.state, mesh_changed=True)
        self._say(f"loaded {run_dir} (group {shaper.base.name}, mesh {shaper.resolution})")

    def export_svg(self, path=None) -> Path:
        """The tiling as vector outlines (:func:`escherkit.pictures.export.save_tiling_svg`)."""
        path = Path(path or Path(self.folder) / "tiling.svg")
        save_tiling_svg(path, self.mesh, self.V, self.group, phi=self.phi,
                        colouring=self.colouring)
        self._say(f"wrote {path}")
        return path

    def export_png(self, path=None, size: int = 1024) -> Path:
        """The tiling as a picture (:func:`escherkit.tiling_image`, flat grey texture)."""
        path = Path(path or Path(self.folder) / "tiling.png")
        tex = np.full((1, 8, 8), 0.9, dtype=np.float32)
        img = tiling_image(self.mesh, self.V, tex, self.group, phi=self.phi, size=size,
                           colouring=self.colouring)
        save_png(path, img)
        self._say(f"wrote {path}")
        return path

    def export_stl(self, path=None, **kwargs) -> Path:
        """The tile as a printable solid (:func:`escherkit.pictures.export.save_stl`, extra
        ``print``)."""
        path = Path(path or Path(self.folder) / "tile.stl")
        save_stl(path, self.mesh, self.V, **kwargs)
        self._say(f"wrote {path}")
        return path

    # ----------------------------------------------------------------- showing
    def _after(self, res: DragResult) -> None:
        self._show(res.state)
        self._say(res.status)

    def _say(self, text: str) -> None:
        self.status = text
        if self._w is not None:
            self._w["status"].value = text

    def _tile_view(self, V) -> list:
        lo, hi = V.min(axis=0), V.max(axis=0)
        if self._view_box is not None:
            x0, x1, y0, y1 = self._view_box
            if lo[0] >= x0 and hi[0] <= x1 and lo[1] >= y0 and hi[1] <= y1:
                return self._view_box
        c, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.6
        self._view_box = [c[0] - half, c[0] + half, c[1] - half, c[1] + half]
        return self._view_box

    def _show(self, state: ShapeState, mesh_changed: bool = False) -> None:
        """Check the state and draw it (a state that fails the check is not drawn: the
        last valid one stays and the status says so)."""
        shaper = self.shaper
        group = shaper.group_of(state)
        V = np.asarray(state.V)
        extent = default_extent(group, V)
        rings = min(rings_to_cover(group, V, extent), 6)
        while group.copies_per_cell * (2 * rings + 1) ** 2 > MAX_VIEW_COPIES and rings > 1:
            rings -= 1
        with serial():
            maps = tile_copies(group, V, rings)
            report = check_tile(shaper.mesh, group, V, maps=maps)
            if not report.ok:  # the shown copies may not cover the check's window
                report = check_tile(shaper.mesh, group, V)
        if not report.ok:
            previous = getattr(self, "_shown_state", None)
            if previous is not None and previous is not state:
                shaper.state = previous
            self._say(f"the fit reached an invalid tile ({report}); kept the last valid one")
            return
        self.report = report
        self._shown_state = state
        self.version += 1
        self._snapshot_dirty = True
        fills = copy_colours(maps, self.colouring, group=group)
        self._geometry = {
            "version": self.version,
            "V": np.round(V, 6).ravel().tolist(),
            "maps": np.round(maps.reshape(len(maps), 6), 6).tolist(),
            "fills": _hex(fills) if self.colouring != "none"
            else ["#ffffff"] * len(maps),
            "tile_view": self._tile_view(V),
            "tiling_view": list(extent),
        }
        if self._w is not None:
            if mesh_changed:
                self._w["canvas"].mesh = self._mesh_payload()
                self._sync_controls()
            self._w["canvas"].geometry = self._geometry

    def _mesh_payload(self) -> dict:
        sh = self.shaper
        mesh, base = sh.mesh, sh.base
        colour = {}
        for i, p in enumerate(base.pairings):
            colour[p.a] = colour[p.b] = TAB10[i % len(TAB10)]
        sides = [{"ids": s.tolist(), "colour": colour.get(k, INK),
                  "mirror": k in base.mirrors} for k, s in enumerate(mesh.sides)]
        handles = [{"v": h.vertex, "kind": h.kind, "freedom": h.freedom, "note": h.note,
                    "orbit": list(h.orbit),
                    "colour": colour.get(h.side, "#f2cf86") if h.side is not None
                    else ("#f2cf86" if h.kind == "corner" else "#c3acd8")}
                   for h in sh.handle_info]
        return {"group": base.name, "resolution": sh.resolution,
                "loop": mesh.boundary_loop.tolist(), "faces": mesh.faces.ravel().tolist(),
                "sides": sides, "handles": handles}

    # ----------------------------------------------------------------- the picture
    def picture(self, dpi: int = 80) -> bytes:
        """PNG of the shown state: the tile with its sides and handles, and its tiling."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(2 * self.size / dpi, self.size / dpi), dpi=dpi)
        ax0, ax1 = fig.subplots(1, 2)
        plot_tile(ax0, self.mesh, self.group, self.V, show_mesh=self.show_mesh)
        H = self.handles
        ax0.scatter(H[:, 0], H[:, 1], s=28, color="#f2cf86", edgecolor=INK, zorder=7)
        x0, x1, y0, y1 = self._geometry["tiling_view"]
        plot_tiling(ax1, self.mesh, self.group, self.V, rings=2, colouring=self.colouring
                    if self.colouring != "none" else "none")
        ax1.set_xlim(x0, x1)
        ax1.set_ylim(y0, y1)
        ax0.set_title(f"{self.shaper.base.name}, mesh {self.shaper.resolution}", fontsize=9)
        ax1.set_title(self.status[:70], fontsize=8)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()

    def _refresh_snapshot(self, *args) -> None:
        if self._w is not None and self._snapshot_dirty:
            self._w["snapshot"].value = self.picture()
            self._snapshot_dirty = False

    # ----------------------------------------------------------------- the widget
    @property
    def widget(self):
        """The ipywidgets box: controls, the two panels, the status line (built once)."""
        if self._w is None:
            self._build()
        return self._w["box"]

    def _build(self) -> None:
        anywidget = require("anywidget", extra="notebooks", purpose="the tile editor")
        widgets = require("ipywidgets", extra="notebooks", purpose="the tile editor")
        import traitlets

        class _Canvas(anywidget.AnyWidget):
            _esm = ESM
            mesh = traitlets.Dict().tag(sync=True)
            geometry = traitlets.Dict().tag(sync=True)
            show_mesh = traitlets.Bool(True).tag(sync=True)
            size = traitlets.Int(360).tag(sync=True)

        canvas = _Canvas(mesh=self._mesh_payload(), geometry=self._geometry,
                         show_mesh=self.show_mesh, size=self.size)
        w = {"canvas": canvas}
        w["group"] = widgets.Dropdown(options=group_names(), value=self.shaper.base.name,
                                      description="group", layout={"width": "210px"})
        w["resolution"] = widgets.Dropdown(
            options=sorted(set(RESOLUTIONS) | {self.shaper.resolution}),
            value=self.shaper.resolution, description="mesh", layout={"width": "150px"})
        w["show_mesh"] = widgets.Checkbox(value=self.show_mesh, description="show mesh",
                                          indent=False, layout={"width": "110px"})
        w["colouring"] = widgets.Dropdown(options=list(COLOURINGS), value=self.colouring,
                                          description="colours", layout={"width": "200px"})
        w["reset"] = widgets.Button(description="reset", layout={"width": "70px"})
        w["undo"] = widgets.Button(description="undo", layout={"width": "70px"})
        w["folder"] = widgets.Text(value=self.folder, description="folder",
                                   layout={"width": "330px"})
        for name in ("load", "save", "svg", "png", "stl"):
            label = {"load": "load run", "save": "save run"}.get(name, name.upper())
            w[name] = widgets.Button(description=label, layout={"width": "84px"})
        w["status"] = widgets.Label(value=self.status)
        w["status"].add_class("ek-status")
        w["snapshot"] = widgets.Image(format="png", value=self.picture(),
                                      layout={"display": "none"})
        w["box"] = widgets.VBox([
            widgets.HBox([w["group"], w["resolution"], w["show_mesh"], w["colouring"],
                          w["reset"], w["undo"]]),
            widgets.HBox([w["folder"], w["load"], w["save"], w["svg"], w["png"], w["stl"]]),
            canvas, w["status"], w["snapshot"]])
        self._snapshot_dirty = False
        self._w = w
        self._syncing = False

        def guarded(fn):
            def run(*args):
                if self._syncing:
                    return
                try:
                    fn(*args)
                except (ValueError, FileNotFoundError, RuntimeError, ImportError,
                        OSError) as err:
                    self._say(f"{type(err).__name__}: {err}")
                self._refresh_snapshot()
            return run

        w["group"].observe(guarded(lambda ch: self.set_group(ch["new"])), names="value")
        w["resolution"].observe(guarded(lambda ch: self.set_group(
            self.shaper.base.name, ch["new"])), names="value")
        w["show_mesh"].observe(guarded(lambda ch: self._set_show_mesh(ch["new"])),
                               names="value")
        w["colouring"].observe(guarded(lambda ch: self._set_colouring(ch["new"])),
                               names="value")
        w["folder"].observe(lambda ch: setattr(self, "folder", ch["new"]), names="value")
        w["reset"].on_click(guarded(lambda b: self.reset()))
        w["undo"].on_click(guarded(lambda b: self.undo()))
        w["load"].on_click(guarded(lambda b: self.load()))
        w["save"].on_click(guarded(lambda b: self.save(overwrite=True)))
        w["svg"].on_click(guarded(lambda b: self.export_svg()))
        w["png"].on_click(guarded(lambda b: self.export_png()))
        w["stl"].on_click(guarded(lambda b: self.export_stl()))
        canvas.on_msg(self._on_msg)
        try:
            from IPython import get_ipython

            ip = get_ipython()
        except ImportError:
            ip = None
        if ip is not None:
            ip.events.register("post_run_cell", self._refresh_snapshot)

    def _sync_controls(self) -> None:
        w = self._w
        self._syncing = True
        try:
            res = self.shaper.resolution
            if res not in w["resolution"].options:
                w["resolution"].options = sorted(set(w["resolution"].options) | {res})
            w["resolution"].value = res
            w["group"].value = self.shaper.base.name
        finally:
            self._syncing = False

    def _set_show_mesh(self, on: bool) -> None:
        self.show_mesh = bool(on)
        if self._w is not None:
            self._w["canvas"].show_mesh = self.show_mesh
        self._snapshot_dirty = True

    def _set_colouring(self, colouring: str) -> None:
        if colouring not in COLOURINGS:
            raise ValueError(f"colouring: expected one of {COLOURINGS}, got {colouring!r}")
        self.colouring = colouring
        self._show(self.shaper.state)

    def _on_msg(self, widget, content, buffers) -> None:
        """Messages of the front end: ``start`` (a drag begins: the state is remembered
        for undo and the other handles are held where they are now), ``drag`` (a few
        steps of the fit toward the pointer), ``end`` (the fit to convergence); each
        ``drag`` / ``end`` is acknowledged after the new state was sent."""
        kind = content.get("type")
        try:
            if kind == "start":
                k = self.shaper.handle_index(int(content["k"]))
                self._push()
                self._anchor = self.shaper.state
                self._say(f"dragging handle {k}: {self.shaper.handle_info[k].note}")
                return
            if kind in ("drag", "end"):
                k = self.shaper.handle_index(int(content["k"]))
                target = (float(content["x"]), float(content["y"]))
                if not all(math.isfinite(t) for t in target):
                    raise ValueError(f"target: expected finite numbers, got {target}")
                anchor = self._anchor or self.shaper.state
                res = self.shaper.drag(k, target, steps=FULL_STEPS if kind == "end"
                                       else LIVE_STEPS, anchor=anchor)
                self._after(res)
                if kind == "end":
                    if self._undo and self._undo[-1][1].same_as(self.shaper.state):
                        self._undo.pop()  # a click without a move
                    self._anchor = None
                    self._refresh_snapshot()
        except (ValueError, KeyError, TypeError) as err:
            self._say(f"ignored a message of the editor's view: {err}")
        finally:
            if kind in ("drag", "end"):
                widget.send({"type": "ack", "seq": content.get("seq")})

    # ----------------------------------------------------------------- display
    def _repr_mimebundle_(self, include=None, exclude=None):
        bundle = self.widget._repr_mimebundle_(include=include, exclude=exclude)
        data = bundle if not isinstance(bundle, tuple) else bundle[0]
        data = dict(data)
        data["image/png"] = base64.b64encode(self.picture()).decode()
        data["text/plain"] = f"TileEditor({self.shaper.base.name}): {self.status}"
        return data

    def __repr__(self) -> str:
        return (f"TileEditor(group={self.shaper.base.name!r}, resolution="
                f"{self.shaper.resolution}, handles={len(self.handle_info)})")
