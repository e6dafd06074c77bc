"""Closest points between surface primitives (Taichi functions), for self-contact.

Both follow Ericson, *Real-Time Collision Detection* (2005): point-triangle by Voronoi regions (section 5.1.5),
segment-segment by clamped parameters (section 5.1.9). Each returns the weights that write the closest points as
combinations of the primitives' corners, which is what the contact response needs to share a correction among them.
"""

import taichi as ti


@ti.func
def point_triangle(p, a, b, c, real: ti.template()):
    """Barycentric weights (wa, wb, wc) of the point of triangle abc closest to p (all (3,) vectors of ``real``)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab.dot(ap), ac.dot(ap)
    w = ti.Vector([1.0, 0.0, 0.0], dt=real)  # vertex region A
    if d1 > 0 or d2 > 0:
        bp = p - b
        d3, d4 = ab.dot(bp), ac.dot(bp)
        cp = p - c
        d5, d6 = ab.dot(cp), ac.dot(cp)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        if d3 >= 0 and d4 <= d3:  # vertex region B
            w = ti.Vector([0.0, 1.0, 0.0], dt=real)
        elif d6 >= 0 and d5 <= d6:  # vertex region C
            w = ti.Vector([0.0, 0.0, 1.0], dt=real)
        elif vc <= 0 and d1 >= 0 and d3 <= 0:  # edge AB
            t = d1 / (d1 - d3)
            w = ti.Vector([1.0 - t, t, 0.0], dt=real)
        elif vb <= 0 and d2 >= 0 and d6 <= 0:  # edge AC
            t = d2 / (d2 - d6)
            w = ti.Vector([1.0 - t, 0.0, t], dt=real)
        elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:  # edge BC
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            w = ti.Vector([0.0, 1.0 - t, t], dt=real)
        else:  # face interior
            denom = va + vb + vc
            inv = 1.0 / denom if denom > 0 else 0.0
            w = ti.Vector([1.0 - (vb + vc) * inv, vb * inv, vc * inv], dt=real)
    return w


@ti.func
def segment_segment(p1, q1, p2, q2, real: ti.template()):
    """Parameters (s, t) in [0, 1] of the closest points p1 + s (q1 - p1) and p2 + t (q2 - p2)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1.dot(d1), d2.dot(d2), d2.dot(r)
    s, t = ti.cast(0.0, real), ti.cast(0.0, real)  # in the scene's precision (a bare 0.0 would make them f32)
    tiny = 1e-30
    if a <= tiny and e <= tiny:
        s, t = 0.0, 0.0
    elif a <= tiny:
        s, t = 0.0, ti.math.clamp(f / e, 0.0, 1.0)
    else:
        c = d1.dot(r)
        if e <= tiny:
            s, t = ti.math.clamp(-c / a, 0.0, 1.0), 0.0
        else:
            b = d1.dot(d2)
            denom = a * e - b * b
            s = ti.math.clamp((b * f - c * e) / denom, 0.0, 1.0) if denom > tiny * a * e else 0.0
            t = (b * s + f) / e
            if t < 0:
                s, t = ti.math.clamp(-c / a, 0.0, 1.0), 0.0
            elif t > 1:
                s, t = ti.math.clamp((b - c) / a, 0.0, 1.0), 1.0
    return ti.Vector([s, t], dt=real)
