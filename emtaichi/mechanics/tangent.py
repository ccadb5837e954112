"""The linearised internal forces of the mass-spring lattice: an exact Jacobian-vector product in Taichi.

For a displacement state ``u`` of a :class:`~emtaichi.mechanics.lattice.Lattice` (and its tension), the internal
force ``F(u)`` of the lattice's static model (springs, volumetric penalty, active fiber pairs; dampers do
not act at rest) has the Jacobian ``J = dF/du``; the tangent stiffness is ``K = -J``. :class:`LatticeTangent`
computes ``J du`` for any ``du`` without forming ``J``, by differentiating each force term in the same
gather structure as the lattice's own force pass:

- spring between ``i`` and ``j`` (chord ``d = x_j - x_i``, length ``l``, rest ``L``): the force on ``i`` is
  ``k_s (1 - L/l) d``, so ``dF_i = k_s [(1 - L/l) dd + (L / l^3)(d . dd) d]`` with ``dd = du_j - du_i``;
- penalty of a cube on corner ``n`` (diagonal ``r = x_n - x_opp``, ``rho = r / |r|``): the force
  ``f_v rho`` varies as ``df_v rho + (f_v / |r|)(I - rho rho^T) dr``, and ``df_v = -(sqrt 3 p a^2 / 4)
  d(V / V0)`` is the directional derivative of the lattice's exact trilinear volume (its invariant form
  ``j1 + corr``, differentiated term by term: the deformation gradient's columns and the three
  hourglass vectors are linear in ``u``);
- active pair of a cube (chord ``c = sum_n w_n x_n``, force ``T c / |c|`` pulling the two points
  together): ``d(T c / |c|) = (T / |c|)(I - c c^T / |c|^2) dc``, ``dc = sum_n w_n du_n``, shared among
  the corners by ``-w_n`` as the force itself.

The state is the lattice's: call ``lattice.prime(ta)`` at ``u`` first (it fills the cubes' ``pen`` and
``act``, which the product reads), then :meth:`LatticeTangent.apply`. Clamps are not applied here: the
product is that of the unconstrained lattice (constraints belong to the solver that uses it).

Fields (the lattice's cube shape ``(nx-1, ny-1, nz-1)``, its dtype): ``dpen`` (N per unit ``du``): the
change of each cube's penalty magnitude; ``dact`` vec3 (N): the change of each cube's active pair.
"""


import math

import taichi as ti

__all__ = ["LatticeTangent"]

_AXIAL = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
_DIAG = ([(sx, sy, 0) for sx in (1, -1) for sy in (1, -1)]
         + [(sx, 0, sz) for sx in (1, -1) for sz in (1, -1)]
         + [(0, sy, sz) for sy in (1, -1) for sz in (1, -1)])
_NEIGHBOURS = [(o, 0.25) for o in _AXIAL] + [(o, 0.5) for o in _DIAG]
_CORNERS = [(sx, sy, sz) for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)]


@ti.data_oriented
class LatticeTangent:
    """Jacobian-vector products ``dF = (dF/du) du`` of a lattice's internal forces at its current state.

    Parameters
    ----------
    lattice : Lattice
        The state (``u``, and ``pen``, ``act`` from its last :meth:`~emtaichi.mechanics.lattice.Lattice.prime`),
        the model switches (penalty, active) and the parameters. Its dampers are ignored.
    """

    def __init__(self, lattice) -> None:
        self.lat = lattice
        self.shape = tuple(lattice.shape)
        self.dtype = lattice.dtype
        cshape = tuple(n - 1 for n in self.shape)
        self.dpen = ti.field(self.dtype, shape=cshape) if lattice.penalty else None
        self.dact = ti.Vector.field(3, self.dtype, shape=cshape) if lattice.active else None

    # -- the pieces ---------------------------------------------------------------------------------
    @ti.func
    def _spring(self, I, o: ti.template(), share: ti.template(), ui, dui, du: ti.template(), ks, a):
        lat = self.lat
        mult = lat.bond_multiplicity(I, o)
        f = ti.Vector.zero(self.dtype, 3)
        if mult > 0:
            J = I + ti.Vector(o)
            L0 = ti.static(math.sqrt(o[0] ** 2 + o[1] ** 2 + o[2] ** 2)) * a
            dd, l, s, q = lat.bond_geometry(I, o, ui, a)
            ext = s * q                                        # 1 - L/l without cancellation
            ddu = du[J] - dui
            f = ((share * mult) * ks) * (ext * ddu + (L0 / (l * l * l)) * dd.dot(ddu) * dd)
        return f

    @ti.func
    def _cube(self, Q, du: ti.template(), p, a):
        """``dpen[Q]`` and ``dact[Q]`` for the perturbation ``du`` (state: the lattice's ``u``, ``act``)."""
        lat = self.lat
        H0 = ti.Vector.zero(self.dtype, 3)
        H1 = ti.Vector.zero(self.dtype, 3)
        H2 = ti.Vector.zero(self.dtype, 3)
        e_ = ti.Vector.zero(self.dtype, 3)
        f_ = ti.Vector.zero(self.dtype, 3)
        g_ = ti.Vector.zero(self.dtype, 3)
        dH0 = ti.Vector.zero(self.dtype, 3)
        dH1 = ti.Vector.zero(self.dtype, 3)
        dH2 = ti.Vector.zero(self.dtype, 3)
        de = ti.Vector.zero(self.dtype, 3)
        df = ti.Vector.zero(self.dtype, 3)
        dg = ti.Vector.zero(self.dtype, 3)
        cv = ti.Vector.zero(self.dtype, 3)
        dcv = ti.Vector.zero(self.dtype, 3)
        for n in ti.static(range(8)):
            s = ti.static(_CORNERS[n])
            uu = lat.u[Q + ti.Vector(s)]
            vv = du[Q + ti.Vector(s)]
            sx = ti.static(2 * s[0] - 1)
            sy = ti.static(2 * s[1] - 1)
            sz = ti.static(2 * s[2] - 1)
            if ti.static(lat.penalty):
                H0 += sx * uu
                H1 += sy * uu
                H2 += sz * uu
                e_ += (sx * sy) * uu
                f_ += (sy * sz) * uu
                g_ += (sx * sz) * uu
                dH0 += sx * vv
                dH1 += sy * vv
                dH2 += sz * vv
                de += (sx * sy) * vv
                df += (sy * sz) * vv
                dg += (sx * sz) * vv
            if ti.static(lat.active):
                w = lat.fiber_of(lat.fiber_w, Q)[n]
                cv += w * uu
                dcv += w * vv
        if ti.static(lat.penalty):
            inv4a = 0.25 / a
            inv2a = 0.5 / a
            H0 *= inv4a
            H1 *= inv4a
            H2 *= inv4a
            dH0 *= inv4a
            dH1 *= inv4a
            dH2 *= inv4a
            e_ *= inv2a
            f_ *= inv2a
            g_ *= inv2a
            de *= inv2a
            df *= inv2a
            dg *= inv2a
            tr = H0[0] + H1[1] + H2[2]
            dtr = dH0[0] + dH1[1] + dH2[2]
            dtr2 = 2.0 * (H0[0] * dH0[0] + H1[1] * dH1[1] + H2[2] * dH2[2]
                          + dH1[0] * H0[1] + H1[0] * dH0[1] + dH2[0] * H0[2] + H2[0] * dH0[2]
                          + dH2[1] * H1[2] + H2[1] * dH1[2])
            ddet = dH0.dot(H1.cross(H2)) + H0.dot(dH1.cross(H2)) + H0.dot(H1.cross(dH2))
            dj1 = dtr + tr * dtr - 0.5 * dtr2 + ddet
            b = H0 + ti.Vector([1.0, 0.0, 0.0], self.dtype)
            c = H1 + ti.Vector([0.0, 1.0, 0.0], self.dtype)
            d = H2 + ti.Vector([0.0, 0.0, 1.0], self.dtype)
            dcorr = (dH0.dot(e_.cross(g_)) + b.dot(de.cross(g_)) + b.dot(e_.cross(dg))
                     + de.dot(c.cross(f_)) + e_.dot(dH1.cross(f_)) + e_.dot(c.cross(df))
                     + dg.dot(f_.cross(d)) + g_.dot(df.cross(d)) + g_.dot(f_.cross(dH2))) / 12.0
            self.dpen[Q] = -ti.static(math.sqrt(3.0) / 4.0) * p * a * a * (dj1 + dcorr)
        if ti.static(lat.active):
            cv += a * (2.0 * lat.fiber_xi[Q[2]] - 1.0)
            c2 = cv.dot(cv)
            t_l = lat.act[Q].dot(cv) / c2                         # T / |c| (act = T c / |c|)
            self.dact[Q] = t_l * (dcv - (cv.dot(dcv) / c2) * cv)

    @ti.func
    def _node(self, I, du: ti.template(), ks, a):
        lat = self.lat
        ui = lat.u[I]
        dui = du[I]
        f = ti.Vector.zero(self.dtype, 3)
        for nb in ti.static(_NEIGHBOURS):
            f += self._spring(I, nb[0], nb[1], ui, dui, du, ks, a)
        if ti.static(lat.penalty or lat.active):
            for n8 in ti.static(range(8)):
                s = ti.static(_CORNERS[n8])
                if lat.has_cube(I, s) > 0:
                    Q = I - ti.Vector(s)
                    if ti.static(lat.penalty):
                        op = ti.static((1 - 2 * s[0], 1 - 2 * s[1], 1 - 2 * s[2]))
                        J = I + ti.Vector(op)
                        r = ti.Vector([-op[0] * a, -op[1] * a, -op[2] * a], self.dtype) + (ui - lat.u[J])
                        rl = r.norm()
                        rho = r / rl
                        dr = dui - du[J]
                        f += self.dpen[Q] * rho + (lat.pen[Q] / rl) * (dr - rho.dot(dr) * rho)
                    if ti.static(lat.active):
                        f -= lat.fiber_of(lat.fiber_w, Q)[n8] * self.dact[Q]
        return f

    # -- kernels ------------------------------------------------------------------------------------
    @ti.kernel
    def _k_cubes(self, du: ti.template(), p: ti.f64, a: ti.f64):
        for i, j in ti.ndrange(self.shape[0] - 1, self.shape[1] - 1):
            for k in range(self.shape[2] - 1):
                self._cube(ti.Vector([i, j, k]), du, ti.cast(p, self.dtype), ti.cast(a, self.dtype))

    @ti.kernel
    def _k_nodes(self, du: ti.template(), out: ti.template(), ks: ti.f64, a: ti.f64):
        for i, j in ti.ndrange(self.shape[0], self.shape[1]):
            for k in range(self.shape[2]):
                I = ti.Vector([i, j, k])
                out[I] = self._node(I, du, ti.cast(ks, self.dtype), ti.cast(a, self.dtype))

    def apply(self, du, out) -> None:
        """``out = (dF/du) du`` (N per the unit of ``du``; fields of the lattice's node shape, vec3, its
        dtype) at the lattice's current state (``u`` and the ``pen``, ``act`` of its last ``prime``)."""
        P = self.lat.params
        if self.lat.penalty or self.lat.active:
            self._k_cubes(du, P.p, P.a)
        self._k_nodes(du, out, P.k, P.a)
