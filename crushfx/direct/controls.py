"""Window controls of the direct model: a panel with the same ``contains`` / ``draw`` surface as
:class:`crushfx.render.panel.Panel`. Seed 000's mouse (left button starts/pauses the crush, right button resets
it) is the window's (render/window.py ``_events``). W A S D / Q E need nothing here: the window's
``sim.apply_acceleration(push)`` turns the force direction of a :class:`DirectSimulation` (a zero push keeps it).
"""

import math

from crushfx.render.input import on_panel

# (attribute of DirectSimulation, label, low, high as multiples of the scene's own value); a label beside its slider
# shows about 12 characters of the panel's width
SLIDERS = (
    ("strength", "force m/s", 0.0, 5.0),
    ("radius", "radius m", 0.1, 5.0),
    ("max_deviation", "max dev. m", 0.05, 4.0),
    ("c", "clamp c", 0.05, 10.0),
    ("noise", "noise", 0.0, 5.0),
    ("bulge", "bulge", 0.0, 5.0),
)


class DirectPanel:
    """GGUI sub-window for a DirectSimulation; sliders write the simulation's attributes directly (the next
    ``step`` or ``refresh`` uses them). ``rect`` is (x, y, w, h) as fractions of the window, y from the top."""

    def __init__(self, sim, rect=(0.0, 0.0, 0.3, 1.0)):
        self.sim = sim
        self.rect = rect
        d = sim.cfg.direct
        self.ranges = {}
        for name, _label, lo, hi in SLIDERS:
            base = getattr(d, name) or 1.0  # a scene value of 0 (noise, bulge) still gets a usable range
            self.ranges[name] = (lo * base, hi * base)

    def contains(self, cursor, shape=None, first_shape=None) -> bool:
        return on_panel(self.rect, cursor, shape, first_shape)

    def draw(self, gui, tuning=None, r=None) -> tuple[set[str], set[str]]:
        """Draw the panel; returns (spring tunings changed: always empty, buttons clicked: "reset", "pause")."""
        sim, clicked = self.sim, set()
        with gui.sub_window("CrushFX direct", *self.rect) as w:
            if r is not None:
                w.text(f"{r.fps:5.1f} fps   sim {r.sim_ms:6.1f} ms   draw {r.draw_ms:6.1f} ms")
            d = sim.direction
            w.text(f"t = {sim.time:.3f} s   {'crushing' if sim.running else 'paused'}")
            w.text(f"force direction ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f})")
            changed_display = False
            for name, label, _lo, _hi in SLIDERS:
                lo, hi = self.ranges[name]
                old = float(getattr(sim, name))
                new = w.slider_float(label, old, float(lo), float(hi))
                if not math.isclose(new, old, rel_tol=1e-9, abs_tol=1e-12):
                    setattr(sim, name, max(float(new), 1e-9) if name in ("radius", "max_deviation", "c") else new)
                    changed_display = True
            if changed_display:
                sim.refresh()  # the clamp settings show at once, even while paused
            if w.button("start / pause (left mouse)"):
                sim.toggle()
            if w.button("reset (right mouse)"):
                clicked.add("reset")
            w.text("WASD / Q E turn the force")
            w.text("F camera follows the body")
        return set(), clicked
