"""Global alignment of the frames of a mosaic: one robust least-squares problem over every frame's transform.

Each frame k has a transform T_k (3x3) from its centred pixels into the mosaic. Every inlier correspondence (p in
frame i, q in frame j) of every link gives the residual T_i(p) - T_j(q) (mosaic pixels); the anchor frame is held at
the identity by a stiff prior (the gauge: position, rotation and scale). For similarity and affine transforms the
residuals are linear in the parameters, so the Jacobian is one constant sparse matrix; scipy's trust-region solver
(least_squares, method "trf", LSMR) with a robust loss then down-weights wrong links. A homography is refined from
the affine solution with a finite-difference Jacobian of the same sparsity. The links between strips close the
loops: without them the transforms are a chain and their errors add up along it (tests/mosaic).

Starting point: the transforms composed along a maximum spanning tree of the links (by inlier count).
Exposure: per frame and channel a gain g so that g_i * mean_i = g_j * mean_j over each overlap, with a prior
pulling every g to 1 (Brown and Lowe 2007, section 6).
"""

from __future__ import annotations

import logging

import numpy as np

from mosaic.graph import Link

logger = logging.getLogger(__name__)

N_PARAMS = {"similarity": 4, "affine": 6, "homography": 8}


def estimate_relative(lk: Link, model: str) -> np.ndarray:
    """3x3 map from frame j's centred pixels into frame i's, fitted to the link's inliers."""
    import cv2

    if model == "similarity":
        M, _ = cv2.estimateAffinePartial2D(lk.uv_j, lk.uv_i, method=cv2.LMEDS)
    else:
        M, _ = cv2.estimateAffine2D(lk.uv_j, lk.uv_i, method=cv2.LMEDS)
    if M is None:
        M = np.hstack([np.eye(2), (lk.uv_i - lk.uv_j).mean(0)[:, None]])
    return np.vstack([M, [0, 0, 1]])


def initial_placement(frames: list[int], links: list[Link], anchor: int, model: str) -> dict[int, np.ndarray]:
    """Transforms composed from the anchor along the maximum spanning tree of the links (Prim, by inliers)."""
    import heapq

    adj: dict[int, list[Link]] = {k: [] for k in frames}
    for lk in links:
        if lk.i in adj and lk.j in adj:
            adj[lk.i].append(lk)
            adj[lk.j].append(lk)
    T = {anchor: np.eye(3)}
    heap: list = []

    def push(k):
        for lk in adj[k]:
            heapq.heappush(heap, (-lk.n_inliers, id(lk), lk))

    push(anchor)
    while heap:
        _, _, lk = heapq.heappop(heap)
        if lk.i in T and lk.j in T:
            continue
        i_T_j = estimate_relative(lk, model)
        if lk.i in T:
            T[lk.j] = T[lk.i] @ i_T_j
            push(lk.j)
        else:
            T[lk.i] = T[lk.j] @ np.linalg.inv(i_T_j)
            push(lk.i)
    return T


def _to_params(T: np.ndarray, model: str) -> np.ndarray:
    T = T / T[2, 2]
    if model == "similarity":
        return np.array([(T[0, 0] + T[1, 1]) / 2, (T[1, 0] - T[0, 1]) / 2, T[0, 2], T[1, 2]])
    if model == "affine":
        return np.array([T[0, 0], T[0, 1], T[1, 0], T[1, 1], T[0, 2], T[1, 2]])
    return T.ravel()[:8].copy()


def _from_params(x: np.ndarray, model: str) -> np.ndarray:
    if model == "similarity":
        a, b, tx, ty = x
        return np.array([[a, -b, tx], [b, a, ty], [0, 0, 1.0]])
    if model == "affine":
        return np.array([[x[0], x[1], x[4]], [x[2], x[3], x[5]], [0, 0, 1.0]])
    return np.append(x, 1.0).reshape(3, 3)


def _linear_rows(uv: np.ndarray, model: str) -> tuple[np.ndarray, np.ndarray]:
    """d(T(p))/d(params) for the linear models: (K, P) for the u and v rows."""
    u, v = uv[:, 0], uv[:, 1]
    one, zero = np.ones_like(u), np.zeros_like(u)
    if model == "similarity":  # u' = a u - b v + tx ; v' = b u + a v + ty
        return np.column_stack([u, -v, one, zero]), np.column_stack([v, u, zero, one])
    return (np.column_stack([u, v, zero, zero, one, zero]), np.column_stack([zero, zero, u, v, zero, one]))


def solve(frames: list[int], links: list[Link], anchor: int, model: str, loss: str = "cauchy",
          loss_scale_px: float = 2.0, initial: dict[int, np.ndarray] | None = None,
          frame_size_px: float = 500.0) -> tuple[dict[int, np.ndarray], dict]:
    """Every frame's transform (frames linked to the anchor only) by robust least squares over all links.

    Returns:
        ({frame: 3x3 centred frame pixels -> mosaic}, {"residual_px_median", "residual_px_p95", "iterations", ...}).
    """
    from scipy.sparse import csr_matrix

    lin = "affine" if model == "homography" else model
    T0 = initial if initial is not None else initial_placement(frames, links, anchor, lin)
    order = sorted(T0)
    col = {k: n for n, k in enumerate(order)}
    P = N_PARAMS[lin]
    use = [lk for lk in links if lk.i in col and lk.j in col]
    x0 = np.concatenate([_to_params(T0[k], lin) for k in order])
    rows, cols, vals, b = [], [], [], []
    r = 0
    for lk in use:
        K = len(lk.uv_i)
        for uv, k, sign in ((lk.uv_i, lk.i, 1.0), (lk.uv_j, lk.j, -1.0)):
            du, dv = _linear_rows(uv, lin)
            c0 = col[k] * P
            rr = np.arange(K)
            for d, off in ((du, r), (dv, r + K)):
                rows.append(np.repeat(rr + off, P))
                cols.append(np.tile(np.arange(c0, c0 + P), K))
                vals.append(sign * d.ravel())
        r += 2 * K
        b.append(np.zeros(2 * K))
    n_corr = r
    # gauge: the anchor stays the identity; affine: a weak pull towards a similarity (no free shear along chains)
    w_gauge = 1e3 * frame_size_px
    ident = _to_params(np.eye(3), lin)
    ca = col[anchor] * P
    for p in range(P):
        rows.append(np.array([r]))
        cols.append(np.array([ca + p]))
        vals.append(np.array([w_gauge if p < P - 2 else 1e3]))
        b.append(np.array([(w_gauge if p < P - 2 else 1e3) * ident[p]]))
        r += 1
    if lin == "affine":
        w = 0.05 * frame_size_px
        for k in order:
            c0 = col[k] * P
            rows += [np.array([r, r]), np.array([r + 1, r + 1])]
            cols += [np.array([c0, c0 + 3]), np.array([c0 + 1, c0 + 2])]
            vals += [np.array([w, -w]), np.array([w, w])]
            b.append(np.zeros(2))
            r += 2
    A = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r, len(order) * P))
    bb = np.concatenate(b)
    x, nfev = _irls(A, bb, x0, n_corr, loss, loss_scale_px)
    T = {k: _from_params(x[col[k] * P:(col[k] + 1) * P], lin) for k in order}
    if model == "homography":
        T, nfev_h = _refine_homography(T, use, anchor, loss, loss_scale_px, frame_size_px)
        nfev += nfev_h
    resid = link_residuals(T, use)
    info = {"frames": len(order), "links": len(use), "correspondences": int(n_corr // 2), "nfev": nfev,
            "residual_px_median": float(np.median(resid)) if len(resid) else float("nan"),
            "residual_px_p95": float(np.percentile(resid, 95)) if len(resid) else float("nan")}
    return T, info


def _weights(r2: np.ndarray, loss: str, c: float) -> np.ndarray:
    """IRLS weights of squared residuals r2 for scipy's robust losses (rho'(z) with z = r2 / c^2)."""
    z = r2 / (c * c)
    if loss == "linear":
        return np.ones_like(z)
    if loss == "huber":
        return np.where(z <= 1, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-12)))
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    return 1.0 / (1.0 + z)  # cauchy


def _irls(A, b: np.ndarray, x0: np.ndarray, n_corr_rows: int, loss: str, c: float, iterations: int = 30
          ) -> tuple[np.ndarray, int]:
    """Robust linear least squares by iteratively reweighted normal equations (scipy.sparse spsolve): a minimum of
    the same robust cost as scipy.optimize.least_squares with that loss, in tens of sparse solves instead of the
    hundreds of LSMR iterations that least_squares took on 22 frames (13 s). Rows [0, n_corr_rows) are
    correspondence coordinates, each weighted by its own residual; the rest (gauge, regularisers) keep weight 1."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    x = x0.copy()
    n = A.shape[0]
    At = A.T.tocsr()
    w = np.ones(n)
    for it in range(iterations):
        r = A @ x - b
        w_new = np.ones(n)
        w_new[:n_corr_rows] = _weights(r[:n_corr_rows] ** 2, loss, c)
        w = w_new
        N = (At @ diags(w) @ A).tocsc()
        x_new = spsolve(N, At @ (w * b))
        step = np.max(np.abs(x_new - x)) if len(x) else 0.0
        x = x_new
        if step < 1e-6 * max(1.0, np.max(np.abs(x))):
            break
    return x, it + 1


def _refine_homography(T: dict[int, np.ndarray], links: list[Link], anchor: int, loss: str, loss_scale_px: float,
                       frame_size_px: float, iterations: int = 15) -> tuple[dict[int, np.ndarray], int]:
    """Gauss-Newton with IRLS weights on the 8 homography parameters of every frame (analytic sparse Jacobian),
    from the affine solution; the perspective terms have a weak prior to zero (a camera looking about straight
    down) and the anchor stays the identity."""
    from scipy.sparse import csr_matrix, diags
    from scipy.sparse.linalg import spsolve

    order = sorted(T)
    col = {k: n for n, k in enumerate(order)}
    P = 8
    x = np.concatenate([_to_params(T[k], "homography") for k in order])
    n_par = len(x)
    w_gauge = 1e3 * frame_size_px
    w_persp = 0.05 * frame_size_px * frame_size_px
    ident = _to_params(np.eye(3), "homography")
    ca = col[anchor] * P
    # the priors' rows are fixed: gauge on every anchor parameter, perspective terms of every frame
    prior_rows = np.arange(P + 2 * len(order))
    prior_cols = np.r_[ca + np.arange(P), (np.arange(len(order))[:, None] * P + np.array([6, 7])).ravel()]
    prior_w = np.r_[np.where(np.arange(P) < 6, w_gauge, w_gauge * frame_size_px), np.full(2 * len(order), w_persp)]
    it = 0
    for it in range(iterations):
        rows, cols, vals, res = [], [], [], []
        r0 = 0
        for lk in links:
            K = len(lk.uv_i)
            d = np.zeros((K, 2))
            for uv, k, sign in ((lk.uv_i, lk.i, 1.0), (lk.uv_j, lk.j, -1.0)):
                h = x[col[k] * P:(col[k] + 1) * P]
                u, v = uv[:, 0], uv[:, 1]
                w = h[6] * u + h[7] * v + 1.0
                xp = (h[0] * u + h[1] * v + h[2]) / w
                yp = (h[3] * u + h[4] * v + h[5]) / w
                d += sign * np.column_stack([xp, yp])
                z = np.zeros_like(u)
                jx = np.column_stack([u / w, v / w, 1 / w, z, z, z, -xp * u / w, -xp * v / w])
                jy = np.column_stack([z, z, z, u / w, v / w, 1 / w, -yp * u / w, -yp * v / w])
                c0 = col[k] * P
                rr = np.arange(K)
                for jac, off in ((jx, r0), (jy, r0 + K)):
                    rows.append(np.repeat(rr + off, P))
                    cols.append(np.tile(np.arange(c0, c0 + P), K))
                    vals.append(sign * jac.ravel())
            res += [d[:, 0], d[:, 1]]
            r0 += 2 * K
        n_corr = r0
        rows.append(prior_rows + r0)
        cols.append(prior_cols)
        vals.append(prior_w)
        res.append(prior_w * np.r_[x[ca:ca + P] - ident, x.reshape(-1, P)[:, 6:8].ravel()])
        r = np.concatenate(res)
        J = csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(len(r), n_par))
        wts = np.ones(len(r))
        wts[:n_corr] = _weights(r[:n_corr] ** 2, loss, loss_scale_px)
        JtW = J.T @ diags(wts)
        N = (JtW @ J).tocsc()
        g = JtW @ r
        scale = np.sqrt(np.maximum(N.diagonal(), 1e-12))
        Dinv = diags(1.0 / scale)
        Ns = (Dinv @ N @ Dinv).tocsc() + diags(np.full(n_par, 1e-9))
        step = -(Dinv @ spsolve(Ns, Dinv @ g))
        x = x + step
        if np.max(np.abs(step * scale)) < 1e-3:  # no parameter moves any residual by a thousandth of a pixel
            break
    return {k: _from_params(x[col[k] * P:(col[k] + 1) * P], "homography") for k in order}, it + 1


def _apply(T: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h = uv @ T[:2, :2].T + T[:2, 2]
    w = uv @ T[2, :2] + T[2, 2]
    return h / w[:, None]


def apply(T: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Points (K, 2) through a 3x3 transform."""
    return _apply(np.asarray(T, float), np.asarray(uv, float).reshape(-1, 2))


def link_residuals(T: dict[int, np.ndarray], links: list[Link]) -> np.ndarray:
    """|T_i(p) - T_j(q)| (mosaic pixels) of every correspondence of the links between placed frames."""
    out = [np.linalg.norm(_apply(T[lk.i], lk.uv_i) - _apply(T[lk.j], lk.uv_j), axis=1)
           for lk in links if lk.i in T and lk.j in T]
    return np.concatenate(out) if out else np.zeros(0)


def solve_gains(n_frames: int, overlaps: list[tuple[int, int, np.ndarray, np.ndarray, float]],
                sigma_n: float = 10.0 / 255, sigma_g: float = 0.1) -> np.ndarray:
    """Per-frame, per-channel gains (n_frames, C) from overlap means: overlaps = (i, j, mean_i (C,), mean_j (C,),
    pixel count). Minimises sum N_ij (g_i m_ij - g_j m_ji)^2 / sigma_n^2 + sum (1 - g_i)^2 / sigma_g^2 (linear)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    if not overlaps:
        return np.ones((n_frames, 1))
    C = len(overlaps[0][2])
    gains = np.ones((n_frames, C))
    for c in range(C):
        rows, cols, vals = [], [], []
        rhs = np.full(n_frames, 1.0 / sigma_g ** 2)
        diag = np.full(n_frames, 1.0 / sigma_g ** 2)
        for i, j, mi, mj, n in overlaps:
            w = n / sigma_n ** 2
            a, bb = float(mi[c]), float(mj[c])
            diag[i] += w * a * a
            diag[j] += w * bb * bb
            rows += [i, j]
            cols += [j, i]
            vals += [-w * a * bb, -w * a * bb]
        A = coo_matrix((np.concatenate([diag, vals]), (np.r_[np.arange(n_frames), rows],
                                                       np.r_[np.arange(n_frames), cols])),
                       shape=(n_frames, n_frames)).tocsc()
        gains[:, c] = spsolve(A, rhs)
    # the overlap term alone is smallest with every gain at 0, so the prior only holds them near 1 against
    # thousands of pixels: back to a mean of 1 over the frames that overlap (the mosaic as bright as its frames)
    linked = sorted({o[0] for o in overlaps} | {o[1] for o in overlaps})
    gains /= np.maximum(gains[linked].mean(axis=0, keepdims=True), 1e-6)
    return np.clip(gains, 0.2, 5.0)

