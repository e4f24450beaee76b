"""The reflector window: filter glass and negative lens as one Mitsuba BSDF (docs/render.md).

A corner cube with a negative lens in its window returns the laser's light in a cone: each
ray is deflected by the lens on the way in and on the way out, and the two deflections add
up to ``k (x - v)`` in tangential direction cosines, ``x`` the exit point in the window
plane and ``v`` the cube vertex projected onto it along the ray (``avgsim.scenes.
CornerCube.lobe_scale``). Over the cube's active area (the overlap of the aperture with its
copy point-reflected through ``v``) the return is therefore uniform, in direction-cosine
space, over that overlap scaled by ``k``: a top hat of half-angle ``k R`` at normal
incidence.

Traced exactly, that chain of delta interfaces connects a camera ray to the small laser
only by chance (about the laser's solid angle over the cone's, 1e-5 and less). This BSDF
keeps the geometry of the cube ray traced (active area, apparent point, TIR, the stop) and
applies the lens where the camera path leaves the glass toward the light: there, instead of
the deterministic deflection, the outgoing direction is spread over the return lobe with
the density it has in the far field, so that next-event estimation toward the laser gives
each camera ray a smooth, nearly noiseless contribution. Toward the camera the window is a
smooth (delta) dielectric interface with the filter's transmittance.

Near field: the return of a source at distance D lands on the source plane spread over the
overlap scaled by ``2 + D k`` (the retroreflection doubles the aperture, the lens adds
``D k``), so the irradiance there is ``E / (2 + D k)^2``, not the far field's
``E / (D k)^2``. The lobe reproduces it exactly, wherever the camera lies inside the
far-field cone, when its scale is ``k + 2 / D``: with ``source`` given the BSDF takes D
per shading point. Without a source (the sun) the far field is used. The overlap the
density is normalised by is the cube's, for the direction from the window's centre
(``centre_x/y/z``) to the source, not each shading point's own (docs/render.md).

Properties: ``int_ior``, ``ext_ior`` (the glass and the outside), ``transmittance`` (the
filter, per crossing), ``lobe_k`` (1/m; 0 gives a smooth window with no lobe),
``lobe_gain`` (the fraction of the entering light the lens returns; the rest walks onto the
mount: ``CornerCube.lobe_gain``), ``radius``
and ``depth`` (the aperture radius and the cube depth, metres), ``source_x/y/z`` (the
laser's position, world frame, metres; optional), ``centre_x/y/z`` (the window's centre,
world frame, metres; with a source, optional).
"""

import dataclasses

import numpy as np

from avgsim.render.trace import _mi

__all__ = ["PLUGIN", "aim_lobes", "aim_scene", "register"]

PLUGIN = "avgsim_retrolobe"
#: The BSDF's class once registered (``register``): ``aim_scene`` finds its instances.
RETROLOBE = None
#: The overlap's area is floored at this fraction of the aperture's (the density capped at
#: 1 / AREA_FLOOR times the face-on value): within a degree of the active area's cut-off.
AREA_FLOOR = 0.02
_REGISTERED = False


def register():
    """Register the ``avgsim_retrolobe`` BSDF with Mitsuba (once per process and variant)."""
    global _REGISTERED, RETROLOBE
    if _REGISTERED:
        return
    mi = _mi()
    import drjit as dr

    class RetroLobe(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)

            def get(name, default):
                return float(props.get(name, default))

            n_in, n_out = get("int_ior", 1.0), get("ext_ior", 1.0)
            self.eta = n_in / n_out
            # Changing parameters (pose-dependent source) enter as opaque variables so a
            # new pose reuses the compiled kernels (docs/render.md, "Kernels reused").
            self.transmittance = dr.opaque(mi.Float, get("transmittance", 1.0))
            self.k = dr.opaque(mi.Float, get("lobe_k", 0.0))
            self.gain = dr.opaque(mi.Float, get("lobe_gain", 1.0))
            self.radius = dr.opaque(mi.Float, get("radius", 1.0))
            self.depth = dr.opaque(mi.Float, get("depth", 0.0))
            self.has_source = "source_x" in props
            # the window's centre: the lobe's overlap is the cube's, for the direction from
            # there to the source, not each shading point's (docs/render.md)
            self.has_centre = self.has_source and "centre_x" in props
            self.centre = [get(f"centre_{c}", 0.0) for c in "xyz"]
            self.aim([get(f"source_{c}", 0.0) for c in "xyz"])
            self.lobe = get("lobe_k", 0.0) > 0.0
            delta_r = mi.BSDFFlags.DeltaReflection | mi.BSDFFlags.FrontSide
            delta_r |= mi.BSDFFlags.BackSide
            delta_t = mi.BSDFFlags.DeltaTransmission | mi.BSDFFlags.FrontSide
            delta_t |= mi.BSDFFlags.BackSide | mi.BSDFFlags.NonSymmetric
            glossy_t = mi.BSDFFlags.GlossyTransmission | mi.BSDFFlags.BackSide
            glossy_t |= mi.BSDFFlags.NonSymmetric
            self.m_components = [delta_r, delta_t, glossy_t] if self.lobe else [delta_r, delta_t]
            flags = delta_r | delta_t
            self.m_flags = (flags | glossy_t) if self.lobe else flags

        def aim(self, source_world):
            """Aim the near-field lobe at a source moved to ``source_world`` (metres): an
            opaque variable, so the compiled kernels stay valid."""
            self.source = mi.Point3f(*(dr.opaque(mi.Float, float(v)) for v in source_world))
            d = [float(a) - b for a, b in zip(source_world, self.centre, strict=True)]
            norm = max(sum(v * v for v in d) ** 0.5, 1e-30)
            self.light_world = mi.Vector3f(*(dr.opaque(mi.Float, v / norm) for v in d))

        # -- the lobe ---------------------------------------------------------------------
        def _scale(self, si):
            """Lobe scale k (+ 2 / D toward a source at distance D), 1/m."""
            if not self.has_source:
                return mi.Float(self.k)
            return self.k + 2.0 / dr.norm(self.source - si.p)

        def _overlap(self, wo):
            """The active area for light arriving from ``wo`` (outside): the projected
            vertex's offset |d| = depth tan(theta_r), theta_r the refracted angle, its
            direction in the window plane, and the overlap's area, floored at
            ``AREA_FLOOR`` of the aperture. Taken from the light's own direction rather
            than the camera path's: a path that is not the three-mirror return (two
            mirrors, total internal reflection at the window, the third) arrives steep,
            and its overlap, near zero, would blow the density up."""
            sin2 = (dr.square(wo.x) + dr.square(wo.y)) / dr.square(self.eta)
            tan_r = dr.sqrt(sin2 / dr.maximum(1.0 - sin2, 1e-12))
            d = self.depth * tan_r
            R = self.radius
            c = dr.clip(d / R, 0.0, 1.0)
            area = 2.0 * dr.square(R) * (dr.acos(c) - c * dr.sqrt(1.0 - dr.square(c)))
            tan_norm = dr.sqrt(dr.square(wo.x) + dr.square(wo.y))
            ex = dr.select(tan_norm > 0, wo.x / dr.maximum(tan_norm, 1e-30), 1.0)
            ey = dr.select(tan_norm > 0, wo.y / dr.maximum(tan_norm, 1e-30), 0.0)
            floor = AREA_FLOOR * dr.pi * dr.square(R)
            return d, ex, ey, area, dr.maximum(area, floor)

        def _lobe_density(self, ctx, si, wi, wo):
            """Density (per unit tangential direction cosine squared) of the return toward
            ``wo`` for the camera path arriving from inside along ``wi``, and whether
            ``wo`` lies in the sampled disc."""
            k = self._scale(si)
            # tangential direction cosines of the specular exit and of wo (outside)
            sx, sy = -self.eta * wi.x, -self.eta * wi.y
            ux, uy = (wo.x - sx) / k, (wo.y - sy) / k  # offset in the window plane, m
            # The active area belongs to the light coming in: from wo when tracing from the
            # camera (wo points at the laser), from the specular exit when tracing light
            # (wi is then where it came from, inside; the retroreflection reverses it).
            if ctx.mode == mi.TransportMode.Radiance and self.has_centre:
                light = si.to_local(self.light_world)
            elif ctx.mode == mi.TransportMode.Radiance:
                light = wo
            else:
                light = mi.Vector3f(sx, sy, dr.sqrt(dr.maximum(1.0 - sx * sx - sy * sy, 0.0)))
            d, ex, ey, area, norm_area = self._overlap(light)
            R2 = dr.square(self.radius)
            a = dr.square(ux - d * ex) + dr.square(uy - d * ey)
            b = dr.square(ux + d * ex) + dr.square(uy + d * ey)
            inside = (a <= R2) & (b <= R2) & (area > 0)
            in_disc = dr.square(ux) + dr.square(uy) <= R2
            density = dr.select(inside, 1.0 / (dr.square(k) * norm_area), 0.0)
            disc_density = 1.0 / (dr.square(k) * dr.pi * R2)
            return density, in_disc, disc_density

        # -- BSDF interface ---------------------------------------------------------------
        def sample(self, ctx, si, sample1, sample2, active=True):
            wi = si.wi
            cos_i = mi.Frame3f.cos_theta(wi)
            r, cos_t, eta_it, eta_ti = mi.fresnel(cos_i, self.eta)
            # Entering from outside, reflection (the window's own glint) is chosen a quarter
            # as often as its Fresnel weight and weighted up to match: most camera rays that
            # reach a reflector then go on into it, and a spot total's noise from this
            # choice drops fourfold in variance. Inside, the Fresnel weight is the choice.
            p_r = dr.select(cos_i > 0, 0.25 * r, r)
            reflect = sample1 <= p_r
            bs = mi.BSDFSample3f()
            bs.wo = dr.select(reflect, mi.reflect(wi), mi.refract(wi, cos_t, eta_ti))
            bs.eta = dr.select(reflect, 1.0, eta_it)
            bs.pdf = dr.select(reflect, p_r, 1.0 - p_r)
            bs.sampled_component = dr.select(reflect, mi.UInt32(0), mi.UInt32(1))
            bs.sampled_type = dr.select(
                reflect,
                mi.UInt32(+mi.BSDFFlags.DeltaReflection),
                mi.UInt32(+mi.BSDFFlags.DeltaTransmission),
            )
            weight = dr.select(
                reflect, r / dr.maximum(p_r, 1e-30), (1.0 - r) / (1.0 - p_r) * self.transmittance
            )
            if self.lobe:
                # leaving the glass toward the light: spread over the lobe's disc
                out = ~reflect & (cos_i < 0)
                k = self._scale(si)
                disk = mi.warp.square_to_uniform_disk_concentric(sample2) * self.radius
                sx, sy = -self.eta * wi.x, -self.eta * wi.y
                wx, wy = sx + k * disk.x, sy + k * disk.y
                t2 = dr.square(wx) + dr.square(wy)
                wo = mi.Vector3f(wx, wy, dr.sqrt(dr.maximum(1.0 - t2, 0.0)))
                density, _, disc_density = self._lobe_density(ctx, si, wi, wo)
                ok = out & (t2 < 1.0)
                bs.wo = dr.select(out, wo, bs.wo)
                bs.pdf = dr.select(out, (1.0 - r) * disc_density * wo.z, bs.pdf)
                bs.sampled_component = dr.select(out, mi.UInt32(2), bs.sampled_component)
                bs.sampled_type = dr.select(
                    out, mi.UInt32(+mi.BSDFFlags.GlossyTransmission), bs.sampled_type
                )
                bs.eta = dr.select(out, eta_it, bs.eta)
                weight = dr.select(
                    out,
                    dr.select(ok, self.gain * self.transmittance * density / disc_density, 0.0),
                    weight,
                )
                bs.pdf = dr.select(out & ~ok, 0.0, bs.pdf)
            return bs, mi.Spectrum(dr.select(active, weight, 0.0))

        def _eval_pdf(self, ctx, si, wo, active):
            if not self.lobe:
                return mi.Float(0.0), mi.Float(0.0)
            wi = si.wi
            cos_i = mi.Frame3f.cos_theta(wi)
            r, _, _, _ = mi.fresnel(cos_i, self.eta)
            density, in_disc, disc_density = self._lobe_density(ctx, si, wi, wo)
            valid = active & (cos_i < 0) & (mi.Frame3f.cos_theta(wo) > 0)
            value = dr.select(
                valid, (1.0 - r) * self.gain * self.transmittance * density * wo.z, 0.0
            )
            pdf = dr.select(valid & in_disc, (1.0 - r) * disc_density * wo.z, 0.0)
            return value, pdf

        def eval(self, ctx, si, wo, active=True):
            return mi.Spectrum(self._eval_pdf(ctx, si, wo, active)[0])

        def pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            value, pdf = self._eval_pdf(ctx, si, wo, active)
            return mi.Spectrum(value), pdf

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"RetroLobe[eta={self.eta}, lobe={self.lobe}]"

    mi.register_bsdf(PLUGIN, lambda props: RetroLobe(props))
    RETROLOBE = RetroLobe
    _REGISTERED = True


def aim_scene(scene, source_world):
    """Aim the reflector windows of a built ``scene`` at a source that has moved.

    Every window that was aimed at a source (its specification had ``source_x/y/z``:
    ``aim_lobes``) is aimed at ``source_world``. The scene's kernels are reused.

    Parameters
    ----------
    scene : mitsuba.Scene
        A scene built with ``avgsim_retrolobe`` windows.
    source_world : (3,) array_like
        The source's new position (the laser's centre), world frame, metres.

    Returns
    -------
    int
        How many windows were aimed.
    """
    count = 0
    for shape in scene.shapes():
        bsdf = shape.bsdf()
        if RETROLOBE is not None and isinstance(bsdf, RETROLOBE) and bsdf.has_source:
            bsdf.aim(source_world)
            count += 1
    return count


def aim_lobes(specs, source_world):
    """The mesh specifications with every reflector window's lobe aimed at a source.

    Copies of the windows' specifications get the source's position, for the near-field
    scale ``k + 2 / D``. Other specifications are returned as they are.

    Parameters
    ----------
    specs : iterable of MeshSpec or dict
        Mesh specifications (and analytic shape dicts, passed through).
    source_world : (3,) array_like or None
        The source's position (the laser's centre), world frame, metres. None: a source
        at infinity (the sun).

    Returns
    -------
    list of MeshSpec or dict
        The specifications in their order; the windows (``avgsim_retrolobe`` BSDFs) as
        aimed copies.
    """

    if source_world is None:
        return list(specs)
    x, y, z = (float(v) for v in source_world)
    out = []
    for spec in specs:
        bsdf = None if isinstance(spec, dict) else spec.bsdf
        if isinstance(bsdf, dict) and bsdf.get("type") == PLUGIN:
            v = np.asarray(spec.vertices, float)
            cx, cy, cz = (float(c) for c in 0.5 * (v.min(0) + v.max(0)))
            spec = dataclasses.replace(
                spec,
                bsdf=bsdf
                | {"source_x": x, "source_y": y, "source_z": z}
                | {"centre_x": cx, "centre_y": cy, "centre_z": cz},
            )
        out.append(spec)
    return out
