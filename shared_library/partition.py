"""Spatially coherent partitions of what a library knows, to seed its subtask factors from.

With ``OnlineConfig.subtask_partition = "voronoi"`` a layer's subtasks are not seeded on the
states whose discovery created them (who found which state first) but on a partition of the
layer's known graph into as many connected cells as the layer has subtasks:

1. the graph: at layer 0 the known map (seen states, an edge where the passive dynamics move
   between two of them); at layer l >= 1 the graph of adjacent layer-(l-1) subtasks (an edge
   where the known map joins two states whose main subtasks, the argmax of D, differ);
2. k seeds by farthest-point sampling on breadth-first distances: the first is the node
   farthest from the node of the smallest id, each next one the node farthest from the seeds
   so far (unreached nodes first, so every component gets a seed while seeds last);
3. breadth-first Voronoi cells: each node joins its nearest seed (ties: the earlier seed);
   every cell is connected;
4. cells are matched to the existing factor columns by overlap (Hungarian assignment), so a
   subtask keeps its name when its region stays where it was;
5. the factors start from the cells (``D`` = 1 on the cell and ``floor`` elsewhere, ``W = D^T``)
   and the KL updates refine them from there.

With ``"communities"`` (the default) layer 0's cells are instead the known map's communities
under the constant Potts model (:func:`community_labels`, resolution
``OnlineConfig.partition_resolution``), and the library births one layer-0 subtask per cell;
steps 4 and 5 are the same, and the layers above use the Voronoi cells of steps 1-3.

Ties are broken by ``ids`` (global state ids at layer 0; the smallest state id of each subtask's
region above), never by discovery order or column names, so the partition is a function of the
known graph and k alone: the same whichever forager found which state first. The library
re-seeds whenever the partition changes (a rebuild that adds states or subtasks); otherwise the
factors are left to the KL updates.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.optimize import linear_sum_assignment
from scipy.sparse.csgraph import breadth_first_order

from mlmdp_marl._validation import check_positive_number
from mlmdp_marl.online import SUBTASK_PARTITIONS, FactorPair

__all__ = [
    "PARTITIONS",
    "community_labels",
    "community_partition",
    "farthest_point_seeds",
    "hop_distances",
    "known_graph",
    "match_labels",
    "medoid_partition",
    "partition_factors",
    "quotient_graph",
    "voronoi_labels",
    "voronoi_partition",
]

PARTITIONS = SUBTASK_PARTITIONS
"""The values of ``OnlineConfig.subtask_partition``."""


def known_graph(passive_dynamics: object, states: np.ndarray) -> sp.csr_array:
    """The undirected graph of the known map: rows/columns in ``states`` order, an edge where
    the passive dynamics move between two distinct known states (either direction)."""
    states = np.asarray(states, dtype=np.int64)
    rows = sp.csr_array(passive_dynamics)[states][:, states]
    graph = sp.csr_array((rows + rows.T) > 0, dtype=np.int8)
    graph.setdiag(0)
    graph.eliminate_zeros()
    return sp.csr_array(graph)


def quotient_graph(graph: sp.csr_array, labels: np.ndarray, n_labels: int) -> sp.csr_array:
    """The graph of adjacent labels: an edge between labels a != b where ``graph`` joins a node
    labelled a to one labelled b; labels < 0 are ignored."""
    coo = sp.coo_array(graph)
    a, b = labels[coo.row], labels[coo.col]
    keep = (a >= 0) & (b >= 0) & (a != b)
    quotient = sp.csr_array(
        (np.ones(int(keep.sum()), dtype=np.int8), (a[keep], b[keep])), shape=(n_labels, n_labels)
    )
    quotient = sp.csr_array((quotient + quotient.T) > 0, dtype=np.int8)
    return quotient


@njit(cache=True)
def _hops_from(indptr: np.ndarray, indices: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Breadth-first hop distances from each source over a symmetric CSR graph, (len(sources),
    n) float64, inf where a source does not reach: the one distance rule of this module."""
    n = indptr.size - 1
    out = np.full((sources.size, n), np.inf)
    queue = np.empty(n, dtype=np.int64)
    for row in range(sources.size):
        distance = out[row]
        head, tail = 0, 1
        queue[0] = sources[row]
        distance[sources[row]] = 0.0
        while head < tail:
            node = queue[head]
            head += 1
            step = distance[node] + 1.0
            for e in range(indptr[node], indptr[node + 1]):
                other = indices[e]
                if distance[other] == np.inf:
                    distance[other] = step
                    queue[tail] = other
                    tail += 1
    return out


def _undirected(graph: sp.csr_array) -> sp.csr_array:
    """The graph's edges in both directions (as ``directed=False`` reads them), int64 CSR."""
    pattern = sp.csr_array(graph, dtype=np.float64)
    pattern = sp.csr_array((pattern + pattern.T) != 0)
    pattern.indptr = pattern.indptr.astype(np.int64)
    pattern.indices = pattern.indices.astype(np.int64)
    return pattern


def hop_distances(graph: sp.csr_array, sources: object) -> np.ndarray:
    """Breadth-first hop distances over ``graph`` read as undirected from each of ``sources``,
    shape (len(sources), n), inf where unreached."""
    undirected = _undirected(graph)
    sources = np.atleast_1d(np.asarray(sources, dtype=np.int64))
    return _hops_from(undirected.indptr, undirected.indices, sources)


def _distances(undirected: sp.csr_array, source: int) -> np.ndarray:
    return _hops_from(undirected.indptr, undirected.indices, np.array([source]))[0]


def farthest_point_seeds(graph: sp.csr_array, k: int, ids: np.ndarray) -> np.ndarray:
    """``k`` seed nodes of ``graph`` by farthest-point sampling on breadth-first distances.

    The first seed is the node farthest from the node of the smallest id; each next seed is
    the node farthest from all seeds so far (unreached nodes count as infinitely far, so each
    component gets a seed while seeds last). Ties go to the smallest id. With ``k`` >= the
    number of nodes every node is a seed (in that order).
    """
    n = graph.shape[0]
    ids = np.asarray(ids)
    k = int(min(k, n))
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(ids, kind="stable")] = np.arange(n)  # tie-break order: by id

    def farthest(distance: np.ndarray) -> int:
        far = np.where(np.isfinite(distance), distance, np.inf)
        best = far.max()
        candidates = np.flatnonzero(far == best)
        return int(candidates[np.argmin(rank[candidates])])

    graph = _undirected(graph)
    start = int(np.argmin(rank))
    first = farthest(_distances(graph, start))
    seeds = [first]
    nearest = _distances(graph, first)
    nearest[first] = -1.0
    for _ in range(1, k):
        nxt = farthest(nearest)
        seeds.append(nxt)
        nearest = np.minimum(nearest, _distances(graph, nxt))
        nearest[seeds] = -1.0
    return np.array(seeds, dtype=np.int64)


def voronoi_labels(graph: sp.csr_array, seeds: np.ndarray) -> np.ndarray:
    """Each node's nearest seed (its index in ``seeds``) by breadth-first distance; ties go to
    the earlier seed, so every cell is connected. Nodes no seed reaches take the label of
    their component's smallest-index node if it has one, else 0."""
    n = graph.shape[0]
    if seeds.size == 0:
        return np.zeros(n, dtype=np.int64)
    distance = hop_distances(graph, seeds)
    labels = np.argmin(distance, axis=0).astype(np.int64)  # first minimum: earlier seed
    unreached = ~np.isfinite(distance.min(axis=0))
    if unreached.any():  # fewer seeds than components: whole components join seed 0's label
        for node in np.flatnonzero(unreached):
            order = breadth_first_order(graph, int(node), directed=False, return_predecessors=False)
            labels[order] = 0
    return labels


def voronoi_partition(graph: sp.csr_array, k: int, ids: np.ndarray) -> np.ndarray:
    """Labels in ``[0, k)`` of the breadth-first Voronoi cells of ``k`` farthest-point seeds
    (fewer distinct labels only if the graph has fewer than ``k`` nodes)."""
    return voronoi_labels(graph, farthest_point_seeds(graph, k, ids))


def _medoid(graph: sp.csr_array, members: np.ndarray, rank: np.ndarray) -> int:
    """The node of ``members`` with the least summed breadth-first distance to the others inside
    the cell (ties: the smallest rank)."""
    if members.size <= 2:
        return int(members[np.argmin(rank[members])])
    inside = graph[members][:, members]
    distance = hop_distances(inside, np.arange(members.size))
    distance[~np.isfinite(distance)] = members.size  # (cells are connected; safety)
    cost = distance.sum(axis=0)
    best = members[cost == cost.min()]
    return int(best[np.argmin(rank[best])])


def medoid_partition(
    graph: sp.csr_array, k: int, ids: np.ndarray, iterations: int = 10
) -> np.ndarray:
    """:func:`voronoi_partition`, then graph k-medoids (Lloyd) iterations: each seed moves to its
    cell's medoid (least summed distance inside the cell; ties: the smallest id) and the cells
    are re-assigned, until the seeds stop moving or after ``iterations`` rounds. The seeds
    then sit in the middle of their places rather than at the map's far points, so the cells
    follow bottlenecks (doors) better."""
    ids = np.asarray(ids)
    n = graph.shape[0]
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(ids, kind="stable")] = np.arange(n)
    seeds = farthest_point_seeds(graph, k, ids)
    labels = voronoi_labels(graph, seeds)
    for _ in range(int(iterations)):
        moved = np.array(
            [_medoid(graph, np.flatnonzero(labels == c), rank) for c in range(seeds.size)],
            dtype=np.int64,
        )
        if np.array_equal(moved, seeds):
            break
        seeds = moved
        labels = voronoi_labels(graph, seeds)
    return labels


def match_labels(labels: np.ndarray, previous: np.ndarray | None, k: int) -> np.ndarray:
    """Rename the cells of ``labels`` (in ``[0, k)``) to the columns of ``previous`` (a factor
    D whose rows are the first nodes of ``labels``) they overlap most (Hungarian assignment on
    the summed row-normalised membership of each cell in each column); cells that overlap no
    column take the remaining names (new subtasks)."""
    labels = np.asarray(labels, dtype=np.int64)
    if previous is None or previous.size == 0 or k == 0:
        return labels.copy()
    old = np.asarray(previous, dtype=np.float64)
    n_old, k_old = old.shape
    rows = old / np.maximum(old.sum(axis=1, keepdims=True), 1e-300)
    overlap = np.zeros((k, max(k, k_old)))
    np.add.at(overlap[:, :k_old], labels[:n_old], rows)
    cell, column = linear_sum_assignment(overlap, maximize=True)
    rename = np.full(k, -1, dtype=np.int64)
    rename[cell] = column
    return rename[labels]


def partition_factors(labels: np.ndarray, k: int, floor: float) -> FactorPair:
    """Factors seeded on a partition: ``D[s, labels[s]] = 1``, ``floor`` elsewhere; ``W = D^T``."""
    n = labels.size
    D = np.full((n, k), float(floor))
    D[np.arange(n), labels] = 1.0
    return FactorPair(D, D.T.copy())


# ----------------------------------------------------------------------------- communities
@njit(cache=True)
def _potts_moves(
    indptr: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    sizes: np.ndarray,
    order: np.ndarray,
    rank: np.ndarray,
    resolution: float,
    label: np.ndarray,
) -> bool:
    """Local moving for the constant Potts model, in place on ``label`` (each node's
    community, named by a node index): each node, in ``order``, joins the community (of its
    neighbours, or its own) that gains the most, until a sweep moves none; True if any moved.

    Moving node i (size n_i) into community C gains ``e(i, C) - resolution n_i N_C`` (e: edge
    weight from i to C, N_C: C's size without i). A node moves only for a strict gain over
    staying; ties between destinations go to the community whose name has the smallest
    ``rank``; a node whose stay is a loss leaves alone, under its own name if that names no
    community, else under the smallest free name (there is one: its community has another
    member). Every move raises the model's score, so the sweeps end."""
    n = sizes.size
    total = np.zeros(n)
    for i in range(n):
        total[label[i]] += sizes[i]
    link = np.zeros(n)
    seen_by = np.full(n, -1)
    touched = np.empty(n, dtype=np.int64)
    any_moved = False
    moved = True
    while moved:
        moved = False
        for i in order:
            own = label[i]
            count = 0
            for e in range(indptr[i], indptr[i + 1]):
                j = indices[e]
                if j == i:
                    continue
                c = label[j]
                if seen_by[c] != i:
                    seen_by[c] = i
                    link[c] = 0.0
                    touched[count] = c
                    count += 1
                link[c] += weights[e]
            total[own] -= sizes[i]
            stay = (link[own] if seen_by[own] == i else 0.0) - resolution * sizes[i] * total[own]
            best, gain = own, stay
            for t in range(count):
                c = touched[t]
                if c == own:
                    continue
                g = link[c] - resolution * sizes[i] * total[c]
                if g > gain or (g == gain and best != own and rank[c] < rank[best]):
                    best, gain = c, g
            if gain < 0.0 and best == own:  # alone (gain 0) beats a community it does not fit
                best = _free_name(total, i)
            total[best] += sizes[i]
            if best != own:
                label[i] = best
                moved = True
                any_moved = True
    return any_moved


@njit(cache=True)
def _free_name(total: np.ndarray, node: int) -> int:
    """A name for a new community of ``node`` alone: its own if free, else the smallest free
    one (``total``: each name's community size, ``node`` already taken out)."""
    if total[node] == 0.0:
        return node
    for name in range(total.size):
        if total[name] == 0.0:
            return name
    return node  # unreachable: a community with another member leaves a name free


def _moves(level: tuple, sizes, key, resolution, label) -> bool:
    """:func:`_potts_moves` over the CSR arrays ``level`` in the order of ``key`` (ties by
    ``key`` too)."""
    order = np.argsort(key, kind="stable").astype(np.int64)
    rank = np.empty(key.size, dtype=np.int64)
    rank[order] = np.arange(key.size)
    indptr, indices, data = level
    return _potts_moves(
        indptr,
        indices,
        data,
        np.ascontiguousarray(sizes, dtype=np.float64),
        order,
        rank,
        float(resolution),
        label,
    )


@njit(cache=True)
def _aggregate(indptr, indices, data, merged, m):
    """The graph of communities: an edge of summed weight between communities a != b (CSR,
    columns ascending), from a symmetric CSR graph and each node's community ``merged``."""
    n = merged.size
    start = np.zeros(m + 1, dtype=np.int64)
    for i in range(n):
        start[merged[i] + 1] += 1
    for a in range(m):
        start[a + 1] += start[a]
    members = np.empty(n, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):
        members[fill[merged[i]]] = i
        fill[merged[i]] += 1
    acc = np.zeros(m)
    mark = np.full(m, -1)
    touched = np.empty(m, dtype=np.int64)
    out_indptr = np.zeros(m + 1, dtype=np.int64)
    out_indices = np.empty(indices.size, dtype=np.int64)
    out_data = np.empty(indices.size)
    nnz = 0
    for a in range(m):
        count = 0
        for p in range(start[a], start[a + 1]):
            i = members[p]
            for e in range(indptr[i], indptr[i + 1]):
                b = merged[indices[e]]
                if b == a:
                    continue
                if mark[b] != a:
                    mark[b] = a
                    acc[b] = 0.0
                    touched[count] = b
                    count += 1
                acc[b] += data[e]
        row = np.sort(touched[:count])
        for t in range(count):
            out_indices[nnz] = row[t]
            out_data[nnz] = acc[row[t]]
            nnz += 1
        out_indptr[a + 1] = nnz
    return out_indptr, out_indices[:nnz], out_data[:nnz]


@njit(cache=True)
def _connected_parts(indptr, indices, labels):
    """Each node's connected part of its cell: a component number per node, (n,)."""
    n = labels.size
    part = np.full(n, -1, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    count = 0
    for root in range(n):
        if part[root] >= 0:
            continue
        part[root] = count
        head, tail = 0, 1
        queue[0] = root
        while head < tail:
            node = queue[head]
            head += 1
            for e in range(indptr[node], indptr[node + 1]):
                other = indices[e]
                if part[other] < 0 and labels[other] == labels[node]:
                    part[other] = count
                    queue[tail] = other
                    tail += 1
        count += 1
    return part


@njit(cache=True)
def _named_by_smallest(labels, ids):
    """Each node's community named by its member with the smallest id (a node index)."""
    n = labels.size
    best = np.full(n, -1, dtype=np.int64)  # per label value (labels are < n)
    for node in range(n):
        c = labels[node]
        if best[c] < 0 or ids[node] < ids[best[c]]:
            best[c] = node
    out = np.empty(n, dtype=np.int64)
    for node in range(n):
        out[node] = best[labels[node]]
    return out


def community_labels(graph: sp.csr_array, ids: np.ndarray, resolution: float) -> np.ndarray:
    """Communities of the known graph by the constant Potts model (Traag et al. 2011), with
    Louvain's moving and aggregation (Blondel et al. 2008): labels in ``[0, m)``, shape (n,).

    The model scores a partition by the edges inside its cells minus ``resolution`` times the
    pairs of nodes in each cell, so two regions of a and b nodes joined by e edges stay apart
    when ``e < resolution a b`` (whatever the size of the rest of the graph: no resolution
    limit), and an open square region of side L stays whole when about ``L**3 <= 4 /
    resolution``. Rooms joined by doors become cells; large open areas are cut into pieces.

    After the aggregation levels, single nodes move again and cells are split into their
    connected parts until neither changes anything, so every cell is connected and no single
    node's move raises the score. Deterministic and a function of the graph and ``ids``
    alone: nodes move in the order of their ids, ties go to the community of the smallest
    id, and cells are numbered by their smallest id.
    """
    check_positive_number(resolution, "resolution")
    ids = np.ascontiguousarray(ids, dtype=np.int64)
    n = graph.shape[0]
    if ids.shape != (n,):
        raise ValueError(f"ids must have one entry per node, shape ({n},); got {ids.shape}")
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    undirected = sp.csr_array(_undirected(graph), dtype=np.float64)
    undirected.setdiag(0)
    undirected.eliminate_zeros()
    undirected.sort_indices()
    base = (
        undirected.indptr.astype(np.int64),
        undirected.indices.astype(np.int64),
        np.ascontiguousarray(undirected.data, dtype=np.float64),
    )
    member = np.arange(n)
    sizes = np.ones(n)
    key = ids.copy()
    level = base
    while True:  # Louvain levels: move, then merge each community into one node
        label = np.arange(key.size)
        _moves(level, sizes, key, resolution, label)
        _, merged = np.unique(label, return_inverse=True)
        m = int(merged.max()) + 1
        if m == key.size:
            break
        member = merged[member]
        level = _aggregate(*level, merged, m)
        sizes = np.bincount(merged, weights=sizes, minlength=m)
        smallest = np.full(m, np.iinfo(np.int64).max)
        np.minimum.at(smallest, merged, key)
        key = smallest
    label = _named_by_smallest(member, ids)
    ones = np.ones(n)
    while True:  # single nodes again, and connected cells, until both hold
        _moves(base, ones, ids, resolution, label)
        split = _named_by_smallest(_connected_parts(base[0], base[1], label), ids)
        if np.array_equal(split, label):
            break
        label = split
    first = np.unique(label)  # node names; number the cells by their names' ids
    number = np.empty(n, dtype=np.int64)
    number[first[np.argsort(ids[first], kind="stable")]] = np.arange(first.size)
    return number[label]


def community_partition(
    graph: sp.csr_array,
    k: int,
    ids: np.ndarray,
    resolution: float,
    labels: np.ndarray | None = None,
) -> np.ndarray:
    """Labels in ``[0, k)``: the :func:`community_labels` cells when there are k of them;
    with fewer cells than k (cells merged as the map grew after their subtasks were born), the
    largest cell is cut in two by :func:`voronoi_partition` inside it until there are k; with
    more, the smallest cell joins its neighbour cell with the most edges to it (ties: the
    smaller label) until there are k. ``labels``: the graph's :func:`community_labels`,
    when the caller has them."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k must be an integer >= 1 (cells wanted); got {k!r}")
    if labels is None:
        labels = community_labels(graph, ids, resolution)
    labels = np.array(labels, dtype=np.int64)
    ids = np.asarray(ids, dtype=np.int64)
    count = int(labels.max()) + 1 if labels.size else 0
    k = int(min(k, graph.shape[0]))
    undirected = _undirected(graph)
    while count < k:
        sizes = np.bincount(labels, minlength=count)
        big = int(np.argmax(sizes))  # ties: the smaller label
        if sizes[big] < 2:
            break
        members = np.flatnonzero(labels == big)
        halves = voronoi_partition(undirected[members][:, members], 2, ids[members])
        labels[members[halves == 1]] = count
        count += 1
    while count > max(k, 1):
        sizes = np.bincount(labels, minlength=count)
        small = int(np.argmin(sizes))
        coo = sp.coo_array(undirected)
        out = (labels[coo.row] == small) & (labels[coo.col] != small)
        links = np.bincount(labels[coo.col[out]], minlength=count)
        target = int(np.argmax(links)) if links.any() else (1 if small == 0 else 0)
        labels[labels == small] = target
        labels[labels > small] -= 1
        count -= 1
    return labels
