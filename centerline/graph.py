"""The skeleton's pixel graph and its branches, vectorised (skan's semantics, without its costs).

:func:`pixel_graph` builds the same graph as ``skan.csr.skeleton_to_csgraph`` (8-connected
skeleton pixels, edge lengths 1 and sqrt 2, clusters of junction pixels reduced to their minimum
spanning tree) and :func:`branches` the same decomposition as ``skan.Skeleton``'s paths (maximal
chains of degree-2 pixels between tips / junctions, and isolated cycles). The tests check both
against skan on random skeletons.

Why not skan itself, per view (measured on 460 truth-mask views of the bench, 640x480, skeletons of
~400 pixels; CPU per call): ``skan.Skeleton`` 1.2 ms median, of which ``skeleton_to_csgraph``
1.0 ms (its junction step loops in Python over every non-junction pixel and converts the sparse
matrix four times); these functions take ~0.1-0.2 ms together. And ``skan.Skeleton`` compiles numba
functions (``_build_paths`` and ``_walk_path`` are ``cache=False``, and its ``jitclass`` graphs
cannot be cached at all): ~1.8-3 s CPU in every fresh worker process, which no ``NUMBA_CACHE_DIR``
removes. Nothing here uses numba.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

# 8-neighbourhood offsets (row, col) in raveled order, and their lengths.
_OFFSETS = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)])
_LENGTHS = np.hypot(_OFFSETS[:, 0], _OFFSETS[:, 1])


def pixel_graph_arrays(skel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`pixel_graph`'s graph as its CSR arrays (no ``csr_matrix``: its constructor's checks
    cost ~50 us, and :func:`centerline.extract` prunes the graph before it needs one).

    Returns
    -------
    data : (E,) float64
        Edge lengths (1 or sqrt 2 pixels), CSR order.
    indices : (E,) int
        Column indices, sorted per row.
    indptr : (P + 1,) int
    coordinates : (P, 2) int
        (row, col) of each pixel, row-major order.

    Parameters
    ----------
    skel : (H, W) bool
        A thin (one pixel wide) skeleton image.
    """
    skel = np.asarray(skel, bool)
    H, W = skel.shape
    rows, cols = np.nonzero(skel)
    P = rows.size
    # Pixel index per position of the zero-padded image, raveled (-1: not a skeleton pixel).
    Wp = W + 2
    index = np.full((H + 2) * Wp, -1, np.int64)
    flat = (rows + 1) * Wp + (cols + 1)
    index[flat] = np.arange(P)
    # (P, 8) neighbour index per pixel; offsets in raveled order, so each row's neighbours come
    # out sorted by index. (One flat gather: cheaper than two broadcast index arrays.)
    nb = index[flat[:, None] + (_OFFSETS[:, 0] * Wp + _OFFSETS[:, 1])]
    valid = nb >= 0
    src = np.repeat(np.arange(P), valid.sum(1))
    dst = nb[valid]
    w = _LENGTHS[np.nonzero(valid)[1]]
    deg = np.bincount(src, minlength=P)
    junction = deg >= 3
    jj = junction[src] & junction[dst]
    if jj.any():
        # skan's _mst_junctions: only the minimum spanning tree of the junction-junction edges
        # is kept. Kruskal over the (few) such edges, in the order scipy's minimum_spanning_tree
        # takes them (stable by length, then row-major), so ties give the same tree as skan.
        ju = np.flatnonzero(jj & (src < dst))
        parent: dict[int, int] = {}

        def find(x: int) -> int:
            while parent.get(x, x) != x:
                x = parent[x]
            return x

        cut = []
        for e in ju[np.argsort(w[ju], kind="stable")].tolist():
            ra, rb = find(int(src[e])), find(int(dst[e]))
            if ra == rb:
                cut.append(e)
            else:
                parent[ra] = rb
        if cut:
            key = np.minimum(src, dst) * P + np.maximum(src, dst)
            # (The few cut edges one by one: cheaper than np.isin on ~10^3 keys.)
            keep = np.ones(key.size, bool)
            for c in key[cut].tolist():
                keep &= key != c
            src, dst, w = src[keep], dst[keep], w[keep]
    indptr = np.concatenate((np.zeros(1, np.int64), np.cumsum(np.bincount(src, minlength=P))))
    return w, dst, indptr, np.stack([rows, cols], -1)


def pixel_graph(skel: np.ndarray) -> tuple[csr_matrix, np.ndarray, np.ndarray]:
    """The skeleton's pixel graph, as ``skan.csr.skeleton_to_csgraph`` builds it.

    Parameters
    ----------
    skel : (H, W) bool
        A thin (one pixel wide) skeleton image.

    Returns
    -------
    graph : (P, P) csr_matrix of float64
        Symmetric; entry (i, j) is the distance (1 or sqrt 2 pixels) between adjacent skeleton
        pixels i and j; column indices sorted per row. Within a cluster of adjacent junction
        pixels (degree >= 3) only the cluster's minimum spanning tree is kept (as skan does), so
        a junction does not form tiny cycles.
    coordinates : (P, 2) int
        (row, col) of each pixel, pixels in raveled (row-major) order.
    degrees : (P,) int
        Number of neighbours of each pixel in ``graph``.
    """
    w, dst, indptr, coordinates = pixel_graph_arrays(skel)
    P = len(coordinates)
    graph = csr_matrix((w.astype(float), dst, indptr), shape=(P, P))
    return graph, coordinates, np.diff(indptr)


def branches(graph: csr_matrix, degrees: np.ndarray) -> list[np.ndarray]:
    """The skeleton's branches, as ``skan.Skeleton``'s paths.

    Parameters
    ----------
    graph : (P, P) csr_matrix
        Symmetric pixel graph (:func:`pixel_graph`).
    degrees : (P,) int

    Returns
    -------
    list of (N,) int arrays
        Pixel indices of each maximal chain of degree-2 pixels with its two end pixels (tips or
        junctions), in order along the chain; an isolated cycle starts and ends at the same pixel.
    """
    return branches_csr(graph.indptr, graph.indices, degrees)


def branches_csr(indptr_a: np.ndarray, indices_a: np.ndarray, degrees: np.ndarray) -> list[np.ndarray]:
    """:func:`branches` of the graph given by its CSR arrays ``indptr`` (P + 1,), ``indices`` (E,)."""
    indptr = indptr_a.tolist()
    indices = indices_a.tolist()
    deg = np.asarray(degrees).tolist()
    P = len(deg)
    seen = [False] * P   # degree-2 pixels already on a branch
    out: list[np.ndarray] = []
    done_pairs: set[tuple[int, int]] = set()  # direct end-to-end edges already emitted

    def walk(start: int, nxt: int) -> list[int]:
        path = [start]
        prev, cur = start, nxt
        while True:
            path.append(cur)
            if deg[cur] != 2 or cur == start:
                return path
            seen[cur] = True
            a, b = indices[indptr[cur]], indices[indptr[cur] + 1]
            prev, cur = cur, (b if a == prev else a)

    dg = np.asarray(degrees)
    for node in np.flatnonzero((dg != 2) & (dg != 0)).tolist():
        for k in range(indptr[node], indptr[node + 1]):
            n = indices[k]
            if deg[n] == 2:
                if not seen[n]:
                    out.append(np.array(walk(node, n)))
            elif (n, node) not in done_pairs:
                done_pairs.add((node, n))
                out.append(np.array([node, n]))
    # Isolated cycles (no tip or junction on them): rare.
    for node in np.flatnonzero((dg == 2) & ~np.array(seen, bool)).tolist():
        if not seen[node]:
            seen[node] = True
            out.append(np.array(walk(node, indices[indptr[node]])))
    return out


__all__ = ["pixel_graph", "pixel_graph_arrays", "branches", "branches_csr"]
