"""An independent transcription of /work/docs/physics.md (parts 1 and 2), used only by tests.

It was written from the text of docs/physics.md alone, without reading torchmpm's
reference or kernels, so that agreement between the two is evidence that both
read the contract the same way. It is deliberately plain: a dense grid, one
batch element, float64 torch ops (so autograd through it gives gradients to
compare with torchmpm's hand-derived backward), no fast paths.

Tensor shapes (one batch element, N particles, D = dim):
    x, v: (N, D); C, F, S: (N, D, D); m, V, mu, lam: (N,); material: (N,) int
    in 0..6; Jp, theta_c, theta_s, xi, tau_y, phi_f: (N,).
Colliders are `Collider` records (below), applied in list order.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Optional

import torch

NEO_HOOKEAN, FIXED_COROTATED, LINEAR, FLUID, SNOW, SAND, VON_MISES = range(7)


def signed_svd(F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """SVD F = U diag(s) V^T with det U = det V = +1 ((N,D,D) -> U (N,D,D), s (N,D), V (N,D,D)).

    The sign of the smallest singular value's vectors is flipped where needed, so a
    negative s[..., -1] means det F < 0 (docs/physics.md, fixed corotated).
    """
    U, s, Vh = torch.linalg.svd(F)
    V = Vh.transpose(-1, -2)
    D = F.shape[-1]
    su = torch.sign(torch.linalg.det(U))
    sv = torch.sign(torch.linalg.det(V))
    last = torch.zeros(D, dtype=F.dtype)
    last[-1] = 1.0
    # column multiplier: 1 except the last (smallest) column, which gets det's sign
    mu_ = 1 + (su[:, None] - 1) * last
    mv_ = 1 + (sv[:, None] - 1) * last
    U = U * mu_[:, None, :]
    V = V * mv_[:, None, :]
    s = s * mu_ * mv_
    return U, s, V


def _usv(U: torch.Tensor, z: torch.Tensor, V: torch.Tensor) -> torch.Tensor:
    return U @ torch.diag_embed(z) @ V.transpose(-1, -2)


def fixed_corotated_P(F: torch.Tensor, mu: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    U, s, V = signed_svd(F)
    R = U @ V.transpose(-1, -2)
    J = torch.linalg.det(F)
    FinvT = torch.linalg.inv(F).transpose(-1, -2)
    return 2 * mu[:, None, None] * (F - R) + (lam * (J - 1) * J)[:, None, None] * FinvT


def neo_hookean_P(F, mu, lam):
    J = torch.linalg.det(F)
    FinvT = torch.linalg.inv(F).transpose(-1, -2)
    return mu[:, None, None] * (F - FinvT) + (lam * torch.log(J))[:, None, None] * FinvT


def linear_P(F, mu, lam):
    D = F.shape[-1]
    I = torch.eye(D, dtype=F.dtype)
    tr = torch.diagonal(F - I, dim1=-2, dim2=-1).sum(-1)
    return mu[:, None, None] * (F + F.transpose(-1, -2) - 2 * I) + (lam * tr)[:, None, None] * I


def fluid_P(F, mu, lam):
    J = torch.linalg.det(F)
    FinvT = torch.linalg.inv(F).transpose(-1, -2)
    return (lam * (J - 1) * J)[:, None, None] * FinvT


def hencky_stvk_P(F, mu, lam):
    U, s, V = signed_svd(F)
    e = torch.log(s)
    d = (2 * mu[:, None] * e + lam[:, None] * e.sum(-1, keepdim=True)) / s
    return _usv(U, d, V)


def stress(F, S, material, mu, lam, Jp, xi):
    """First Piola-Kirchhoff stress plus actuation F S, per particle ((N,D,D))."""
    h = torch.exp(xi * (1 - Jp))
    P = torch.zeros_like(F)
    table = {
        NEO_HOOKEAN: lambda sel: neo_hookean_P(F[sel], mu[sel], lam[sel]),
        FIXED_COROTATED: lambda sel: fixed_corotated_P(F[sel], mu[sel], lam[sel]),
        LINEAR: lambda sel: linear_P(F[sel], mu[sel], lam[sel]),
        FLUID: lambda sel: fluid_P(F[sel], mu[sel], lam[sel]),
        SNOW: lambda sel: fixed_corotated_P(F[sel], mu[sel] * h[sel], lam[sel] * h[sel]),
        SAND: lambda sel: hencky_stvk_P(F[sel], mu[sel], lam[sel]),
        VON_MISES: lambda sel: hencky_stvk_P(F[sel], mu[sel], lam[sel]),
    }
    for k, fn in table.items():
        sel = material == k
        if bool(sel.any()):
            P = P.index_put((sel.nonzero()[:, 0],), fn(sel))
    return P + F @ S


def return_map(Fs, material, mu, lam, Jp, theta_c, theta_s, xi, tau_y, phi_f):
    """F' and Jp' after the return map (docs/physics.md), (N,D,D) and (N,)."""
    N, D, _ = Fs.shape
    Fout = Fs
    Jout = Jp
    idx = lambda sel: (sel.nonzero()[:, 0],)
    sel = material == FLUID
    if bool(sel.any()):
        J = torch.linalg.det(Fs[sel])
        Fn = J[:, None, None] ** (1.0 / D) * torch.eye(D, dtype=Fs.dtype)
        Fout = Fout.index_put(idx(sel), Fn)
    sel = material == SNOW
    if bool(sel.any()):
        U, s, V = signed_svd(Fs[sel])
        z = torch.minimum(torch.maximum(s, (1 - theta_c[sel])[:, None]), (1 + theta_s[sel])[:, None])
        Fout = Fout.index_put(idx(sel), _usv(U, z, V))
        Jout = Jout.index_put(idx(sel), Jp[sel] * s.prod(-1) / z.prod(-1))
    sel = material == VON_MISES
    if bool(sel.any()):
        U, s, V = signed_svd(Fs[sel])
        e = torch.log(s)
        ed = e - e.sum(-1, keepdim=True) / D
        nd = torch.linalg.norm(ed, dim=-1)
        dg = nd - tau_y[sel] / (2 * mu[sel])
        e = torch.where((dg > 0)[:, None], e - dg[:, None] * ed / nd[:, None], e)
        Fout = Fout.index_put(idx(sel), _usv(U, torch.exp(e), V))
    sel = material == SAND
    if bool(sel.any()):
        U, s, V = signed_svd(Fs[sel])
        e = torch.log(s)
        tr = e.sum(-1, keepdim=True)
        ed = e - tr / D
        nd = torch.linalg.norm(ed, dim=-1)
        sp = torch.sin(phi_f[sel])
        # 3D: the cone through the Mohr-Coulomb compression corners; 2D: plane-strain Mohr-Coulomb.
        alpha = sp / math.sqrt(2.0) if D == 2 else math.sqrt(2.0 / 3.0) * 2 * sp / (3 - sp)
        m_, l_ = mu[sel], lam[sel]
        dg = nd + (D * l_ + 2 * m_) / (2 * m_) * tr[:, 0] * alpha
        e_new = torch.where((dg > 0)[:, None], e - dg[:, None] * ed / nd[:, None], e)
        z = torch.where((tr >= 0), torch.ones_like(e), torch.exp(e_new))
        Fout = Fout.index_put(idx(sel), _usv(U, z, V))
    return Fout, Jout


# ---------------------------------------------------------------- colliders


@dataclass
class Collider:
    """A rigid collider: shape name and parameters, pose t (D,), Q (D,D), velocity u (D,),
    angular velocity w (scalar tensor in 2D, (3,) in 3D), friction c (float, inf = sticky).

    shape: 'half_space' (n0), 'sphere' (r), 'box' (h), 'capsule' (a, r),
    'height' (H: (n,) in 2D or (n0, n2) in 3D, origin: (1,) / (2,), spacing: (1,) / (2,)),
    'sdf' (G: (R0,..) values at origin + i * spacing, origin, spacing; D-linear).
    """

    shape: str
    t: torch.Tensor
    Q: torch.Tensor
    u: torch.Tensor
    w: torch.Tensor
    c: float
    p: dict = field(default_factory=dict)


def _lerp_field(G, y, origin, spacing, clamp: bool):
    """D-linear interpolation of samples G at y ((M,k) -> value (M,), grad (M,k), inside (M,))."""
    k = y.shape[-1]
    size = torch.tensor(G.shape, dtype=y.dtype)
    u = (y - origin) / spacing
    inside = ((u >= 0) & (u <= size - 1)).all(-1)
    zero_grad = torch.zeros_like(u, dtype=torch.bool)
    if clamp:
        zero_grad = (u < 0) | (u > size - 1)
        u = torch.minimum(torch.maximum(u, torch.zeros_like(u)), size - 1)
    cell = torch.floor(u).clamp(min=0)
    cell = torch.minimum(cell, size - 2).detach()
    f = u - cell
    ci = cell.long()
    val = torch.zeros(y.shape[0], dtype=y.dtype)
    grad = torch.zeros_like(y)
    for corner in itertools.product((0, 1), repeat=k):
        cc = torch.tensor(corner)
        ii = (ci + cc).clone()
        for a in range(k):
            ii[:, a] = ii[:, a].clamp(0, G.shape[a] - 1)
        g = G[tuple(ii[:, a] for a in range(k))]
        wts = [f[:, a] if corner[a] else 1 - f[:, a] for a in range(k)]
        wprod = torch.ones_like(val)
        for a in range(k):
            wprod = wprod * wts[a]
        val = val + wprod * g
        for a in range(k):
            dw = torch.ones_like(val) * (1.0 if corner[a] else -1.0) / spacing[a]
            for b_ in range(k):
                if b_ != a:
                    dw = dw * wts[b_]
            grad = torch.cat([grad[:, :a], (grad[:, a] + dw * g)[:, None], grad[:, a + 1:]], dim=1)
    grad = torch.where(zero_grad, torch.zeros_like(grad), grad)
    return val, grad, inside


def collider_phi_grad(col: Collider, x: torch.Tensor):
    """Signed distance, world gradient and contact eligibility at world points x ((M,D))."""
    D = x.shape[-1]
    y = (x - col.t) @ col.Q  # y = Q^T (x - t), row form
    ok = torch.ones(x.shape[0], dtype=torch.bool)
    if col.shape == "half_space":
        n0 = col.p["n0"]
        return (x - col.t) @ n0, n0.expand_as(x), ok
    if col.shape == "sphere":
        ny = torch.linalg.norm(y, dim=-1)
        gy = y / ny.clamp(min=1e-300)[:, None]
        phi = ny - col.p["r"]
    elif col.shape == "box":
        h = col.p["h"]
        q = y.abs() - h
        qp = torch.clamp(q, min=0)
        nqp = torch.linalg.norm(qp, dim=-1)
        qmax, arg = q.max(dim=-1)  # torch.max returns the first (lowest) index on ties
        phi = nqp + torch.clamp(qmax, max=0)
        outside = (q > 0).any(-1)
        g_out = torch.sign(y) * qp / nqp.clamp(min=1e-300)[:, None]
        g_in = torch.nn.functional.one_hot(arg, D).to(y.dtype) * torch.sign(y)
        gy = torch.where(outside[:, None], g_out, g_in)
    elif col.shape == "capsule":
        a, r = col.p["a"], col.p["r"]
        hh = torch.clamp((y @ a) / (a @ a), -1, 1)
        d = y - hh[:, None] * a
        nd = torch.linalg.norm(d, dim=-1)
        phi = nd - r
        gy = d / nd.clamp(min=1e-300)[:, None]
    elif col.shape == "height":
        horiz = [0] if D == 2 else [0, 2]
        yh = y[:, horiz]
        Hv, dH, _ = _lerp_field(col.p["H"], yh, col.p["origin"], col.p["spacing"], clamp=True)
        phi = y[:, 1] - Hv
        cols = [None] * D
        cols[1] = torch.ones_like(phi)
        for j, a in enumerate(horiz):
            cols[a] = -dH[:, j]
        gy = torch.stack(cols, dim=-1)
    elif col.shape == "sdf":
        phi, gy, ok = _lerp_field(col.p["G"], y, col.p["origin"], col.p["spacing"], clamp=False)
    else:
        raise ValueError(col.shape)
    return phi, gy @ col.Q.T, ok


def friction_project(v, n, c: float, eps: float = 1e-30):
    """Supplement eqs 102-107 on rows v, n ((M,D)); c = inf is sticky."""
    ln = (v * n).sum(-1)
    vt = v - ln[:, None] * n
    if math.isinf(c):
        return torch.where((ln < 0)[:, None], torch.zeros_like(v), v)
    lt = torch.sqrt((vt * vt).sum(-1) + eps)
    lts = torch.clamp(lt + c * torch.clamp(ln, max=0), min=0)
    return (lts / lt)[:, None] * vt + torch.clamp(ln, min=0)[:, None] * n


def apply_collider(col: Collider, xi: torch.Tensor, vi: torch.Tensor, active: torch.Tensor):
    phi, g, ok = collider_phi_grad(col, xi)
    hit = active & ok & (phi <= 0)
    gn = torch.linalg.norm(g, dim=-1)
    fallback = col.Q[:, 1].expand_as(g)
    zero = gn == 0
    n = torch.where(zero[:, None], fallback, g / torch.where(zero, torch.ones_like(gn), gn)[:, None])
    r = xi - col.t
    if xi.shape[-1] == 2:
        vc = col.u + col.w * torch.stack([-r[:, 1], r[:, 0]], dim=-1)
    else:
        vc = col.u + torch.linalg.cross(col.w.expand_as(r), r, dim=-1)
    vrel = friction_project(vi - vc, n, col.c)
    return torch.where(hit[:, None], vc + vrel, vi)


# ---------------------------------------------------------------- the step


def independent_step(x, v, C, F, m, V, mu, lam, S, material, Jp, theta_c, theta_s, xi, tau_y,
                     phi_f, *, dx: float, R: int, dt: float, g, b: int, c_wall: float,
                     colliders: Optional[list] = None):
    """One MLS-MPM step n -> n+1; returns x', v', C', F', Jp' (shapes as the inputs)."""
    N, D = x.shape
    dtype = x.dtype
    inv_dx = 1.0 / dx
    g = torch.as_tensor(g, dtype=dtype)
    P = stress(F, S, material, mu, lam, Jp, xi)
    G = -4 * inv_dx**2 * dt * V[:, None, None] * P @ F.transpose(-1, -2) + m[:, None, None] * C
    base = torch.floor(x * inv_dx - 0.5).detach()
    fx = x * inv_dx - base
    w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
    basei = base.long()
    assert bool((basei >= 0).all()) and bool((basei + 2 <= R - 1).all())
    strides = torch.tensor([R ** (D - 1 - d) for d in range(D)])
    Ng = R ** D
    mg = torch.zeros(Ng, dtype=dtype)
    pg = torch.zeros(Ng, D, dtype=dtype)
    offsets = list(itertools.product(range(3), repeat=D))
    stencil = []
    for o in offsets:
        ot = torch.tensor(o, dtype=dtype)
        Nw = torch.ones(N, dtype=dtype)
        for d in range(D):
            Nw = Nw * w[o[d]][:, d]
        dpos = (ot - fx) * dx
        flat = ((basei + torch.tensor(o)) * strides).sum(-1)
        stencil.append((Nw, dpos, flat))
        mg = mg.index_add(0, flat, Nw * m)
        pg = pg.index_add(0, flat, Nw[:, None] * (m[:, None] * v + (G @ dpos[:, :, None])[:, :, 0]))
    active = mg > 0
    vg = torch.where(active[:, None], pg / torch.where(active, mg, torch.ones_like(mg))[:, None] + dt * g,
                     torch.zeros_like(pg))
    node = torch.stack(torch.meshgrid(*[torch.arange(R)] * D, indexing="ij"), -1).reshape(-1, D)
    xnode = node.to(dtype) * dx
    for col in colliders or []:
        vg = apply_collider(col, xnode, vg, active)
    eps = 1e-30 if dtype == torch.float64 else 1e-20
    for d in range(D):
        e = torch.zeros(D, dtype=dtype)
        e[d] = 1.0
        for sel, n in ((node[:, d] < b, e), (node[:, d] > R - 1 - b, -e)):
            proj = friction_project(vg, n.expand_as(vg), c_wall, eps)
            vg = torch.where(sel[:, None], proj, vg)
    vp = torch.zeros_like(x)
    Cp = torch.zeros_like(C)
    for Nw, dpos, flat in stencil:
        vi = vg[flat]
        vp = vp + Nw[:, None] * vi
        Cp = Cp + 4 * inv_dx**2 * Nw[:, None, None] * vi[:, :, None] * dpos[:, None, :]
    Fs = (torch.eye(D, dtype=dtype) + dt * Cp) @ F
    Fn, Jn = return_map(Fs, material, mu, lam, Jp, theta_c, theta_s, xi, tau_y, phi_f)
    return x + dt * vp, vp, Cp, Fn, Jn
