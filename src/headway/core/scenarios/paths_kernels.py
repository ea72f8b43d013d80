"""Compiled search behind :func:`headway.core.scenarios.paths.k_shortest_paths` (numba,
``cache=True``).

Algorithm: Yen's deviation method (Yen 1971) with Lawler's rule (an accepted path is only
deviated from its own deviation node on), kept as a partition of the paths not yet accepted
(Lawler 1972; Murty): each candidate "cell" is the set of paths that share a root with an
accepted path, leave the root's last node by a link no accepted path with that root took, and
never revisit the root. The next path is the least (cost, link sequence) over the cells' least
paths, so no path is generated twice and exactly ``k`` are accepted. A cell's least path comes
from the Martins-Pascoal-Santos shortcut (Martins, Pascoal & Santos 1999): one reverse Dijkstra
per destination, shared by all OD pairs to it, gives ``dist`` to the destination and each node's
smallest-index link on a shortest path. The cell's best first link by ``cost + dist`` followed
by those links, when it is loopless and avoids the root, is the cell's least path. Otherwise the
cell is left pending, with that value and the root plus that first link as a lower bound of its
least path's (cost, link sequence), and solved only if the bound becomes the smallest
candidate: A* with ``dist`` as potential, then the lexicographically smallest loopless path
inside the subgraph of shortest paths. Cells whose bound exceeds the k-th best cost found so
far are dropped. Costs are integers (:func:`headway.core.scenarios.paths.integer_costs`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_INF = 2**63 - 1  # integer cost of "no path"
# Columns of the integer table of candidate entries. Each has a link sequence for ordering:
# ``pool[_OFF:_OFF + _LEN]`` then ``_FIRST`` if >= 0 (a pending cell: its root and the
# smallest first link its least path can take, a lower bound of that path's sequence).
_KIND, _PARENT, _SPUR, _OFF, _LEN, _FIRST = 0, 1, 2, 3, 4, 5
_NCOL = 6
_EXACT, _PENDING = 0, 1
# Columns of the integer table of accepted paths.
_A_OFF, _A_LEN, _A_DEV = 0, 1, 2
# Rows of the node mark table. A mark is "set" when it equals the current stamp of its use, so
# the table is never cleared.
_ROOT, _CLOSED, _GSET, _ON, _WALK, _BFS = 0, 1, 2, 3, 4, 5


# --------------------------------------------------------------------------- compiled helpers
# Element loops, not slice assignment (slow to compile), and np.int64(...), not literal
# arguments (numba compiles the callee once more per literal): both cut compile time.


@njit(cache=True, inline="always")
def _heap_put(keys, vals, i, key, val):  # type: ignore[no-untyped-def]
    """Writes one heap entry (key, val) at position i."""
    keys[i] = key
    vals[i] = val


@njit(cache=True)
def _heap_push(keys, vals, n, key, val):  # type: ignore[no-untyped-def]
    """Binary min-heap on (keys, vals)[:n]; returns the new size."""
    i = n
    while i > 0:
        parent = (i - 1) >> 1
        if keys[parent] <= key:
            break
        _heap_put(keys, vals, i, keys[parent], vals[parent])
        i = parent
    _heap_put(keys, vals, i, key, val)
    return n + 1


@njit(cache=True)
def _heap_pop(keys, vals, n):  # type: ignore[no-untyped-def]
    """Removes the top (read it first from keys[0], vals[0]); returns the new size."""
    n -= 1
    key = keys[n]
    val = vals[n]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= n:
            break
        if c + 1 < n and keys[c + 1] < keys[c]:
            c += 1
        if keys[c] >= key:
            break
        _heap_put(keys, vals, i, keys[c], vals[c])
        i = c
    _heap_put(keys, vals, i, key, val)
    return n


@njit(cache=True)
def _grow1(a, need):  # type: ignore[no-untyped-def]
    """``a`` itself if it has ``need`` entries, else a copy with at least twice as many."""
    if need <= a.shape[0]:
        return a
    b = np.empty(max(need, 2 * a.shape[0]), a.dtype)
    for i in range(a.shape[0]):
        b[i] = a[i]
    return b


@njit(cache=True)
def _grow2(a, need):  # type: ignore[no-untyped-def]
    """Row-wise :func:`_grow1` of a 2-D array."""
    if need <= a.shape[0]:
        return a
    b = np.empty((max(need, 2 * a.shape[0]), a.shape[1]), a.dtype)
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            b[i, c] = a[i, c]
    return b


@njit(cache=True)
def _new_stamp(stamps):  # type: ignore[no-untyped-def]
    stamps[0] += 1
    return stamps[0]


@njit(cache=True)
def _reverse_tree(d, net, dist, nxt, settled, hkeys, hvals):  # type: ignore[no-untyped-def]
    """Dijkstra to ``d`` on reversed links (integer costs). Sets ``dist`` and, per node, the
    smallest-index link on a shortest path to ``d`` (``nxt``): following ``nxt`` gives the
    lexicographically smallest shortest walk. Nodes that may not be passed through are not
    expanded, so they only start paths."""
    lfrom, lto, cost, out_start, out_link, no_through, in_start, in_link = net
    for u in range(dist.shape[0]):
        dist[u] = _INF
        nxt[u] = -1
        settled[u] = False
    dist[d] = 0
    n = _heap_push(hkeys, hvals, np.int64(0), np.int64(0), d)
    while n > 0:
        key = hkeys[0]
        u = hvals[0]
        n = _heap_pop(hkeys, hvals, n)
        if settled[u]:
            continue
        settled[u] = True
        if u != d and no_through[u]:
            continue
        for t in range(in_start[u], in_start[u + 1]):
            e = in_link[t]
            w = lfrom[e]
            if not settled[w] and key + cost[e] < dist[w]:
                dist[w] = key + cost[e]
                n = _heap_push(hkeys, hvals, n, dist[w], w)
    for u in range(dist.shape[0]):
        if u == d or dist[u] == _INF:
            continue
        for t in range(out_start[u], out_start[u + 1]):
            e = out_link[t]
            v = lto[e]
            if v != u and dist[v] != _INF and (v == d or not no_through[v]) \
                    and cost[e] + dist[v] == dist[u]:
                nxt[u] = e
                break


@njit(cache=True)
def _tree_spur(s, d, net, dist, nxt, marks, rst, link_mark, lst, wst, spur):  # type: ignore[no-untyped-def]
    """Lower bound on the cell's spur cost from ``s`` and, when the tree attains it, the
    cell's least spur.

    Returns ``(bound, n)``: ``bound`` is the least ``cost + dist`` over admissible first links
    (``_INF`` if none); ``n > 0`` links written to ``spur`` when the smallest-index first link
    attaining it, followed by ``nxt``, stays loopless and off the root (then that is the least
    spur by cost and link sequence), else 0. ``spur[0]`` is that first link either way.
    """
    lto, cost, out_start, out_link, no_through = net[1], net[2], net[3], net[4], net[5]
    lb = _INF
    best = -1
    for t in range(out_start[s], out_start[s + 1]):
        e = out_link[t]
        v = lto[e]
        if link_mark[e] == lst or marks[_ROOT, v] == rst or dist[v] == _INF \
                or (v != d and no_through[v]):
            continue
        if cost[e] + dist[v] < lb:
            lb = cost[e] + dist[v]
            best = e
    if best < 0:
        return lb, 0
    spur[0] = best
    n = 1
    u = lto[best]
    while u != d:
        if marks[_ROOT, u] == rst or marks[_WALK, u] == wst:
            return lb, 0
        marks[_WALK, u] = wst
        spur[n] = nxt[u]
        n += 1
        u = lto[nxt[u]]
    return lb, n


@njit(cache=True)
def _astar(s, d, bound, net, dist, marks, rst, sst, link_mark, lst, g, hkeys, hvals):  # type: ignore[no-untyped-def]
    """A* from ``s`` to ``d`` in the cell's graph (root nodes blocked, the forbidden links out
    of ``s`` removed, zones not crossed), potential ``dist`` (a consistent lower bound: the
    cell's graph only lacks links and nodes). Settles every node whose key is at most the
    optimum, so ``g`` is exact on all shortest paths. Returns the optimum (``_INF``: none
    within ``bound``)."""
    lto, cost, out_start, out_link, no_through = net[1], net[2], net[3], net[4], net[5]
    g[s] = 0
    marks[_GSET, s] = sst
    n = _heap_push(hkeys, hvals, np.int64(0), dist[s], s)
    limit = bound
    best = _INF
    while n > 0:
        if hkeys[0] > limit:
            break
        u = hvals[0]
        n = _heap_pop(hkeys, hvals, n)
        if marks[_CLOSED, u] == sst:
            continue
        marks[_CLOSED, u] = sst
        if u == d:
            best = g[d]
            limit = best  # go on: ties on other shortest paths
            continue
        for t in range(out_start[u], out_start[u + 1]):
            e = out_link[t]
            v = lto[e]
            if (u == s and link_mark[e] == lst) or marks[_ROOT, v] == rst \
                    or marks[_CLOSED, v] == sst or dist[v] == _INF or (v != d and no_through[v]):
                continue
            ng = g[u] + cost[e]
            if ng + dist[v] > limit:
                continue
            if marks[_GSET, v] != sst or ng < g[v]:
                g[v] = ng
                marks[_GSET, v] = sst
                n = _heap_push(hkeys, hvals, n, ng + dist[v], v)
    return best


@njit(cache=True)
def _mark_shortest(s, d, net, marks, sst, ost, link_mark, lst, g, stack):  # type: ignore[no-untyped-def]
    """Marks (``_ON``) the nodes on shortest ``s``-``d`` paths of the cell, searching back from
    ``d`` over links with ``g(u) + cost == g(v)`` between settled nodes."""
    lfrom, cost, in_start, in_link = net[0], net[2], net[6], net[7]
    marks[_ON, d] = ost
    stack[0] = d
    top = 1
    while top > 0:
        top -= 1
        v = stack[top]
        if v == s:
            continue  # s is never re-entered
        for t in range(in_start[v], in_start[v + 1]):
            e = in_link[t]
            u = lfrom[e]
            if u == v or u == d or marks[_CLOSED, u] != sst or marks[_ON, u] == ost \
                    or (u == s and link_mark[e] == lst) or g[u] + cost[e] != g[v]:
                continue
            marks[_ON, u] = ost
            stack[top] = u
            top += 1


@njit(cache=True)
def _plateau_exit(v, d, net, marks, ost, wst, bst, g, queue):  # type: ignore[no-untyped-def]
    """Whether ``d`` stays reachable from ``v`` on shortest paths without revisiting the walk.
    Only nodes of ``v``'s cost level can be revisited (costs are non-decreasing along a
    shortest path), so reaching ``d`` or a higher level suffices."""
    lto, cost, out_start, out_link = net[1], net[2], net[3], net[4]
    marks[_BFS, v] = bst
    queue[0] = v
    head = 0
    tail = 1
    while head < tail:
        x = queue[head]
        head += 1
        if x == d:
            return True
        for t in range(out_start[x], out_start[x + 1]):
            e = out_link[t]
            y = lto[e]
            if marks[_ON, y] != ost or g[x] + cost[e] != g[y]:
                continue
            if g[y] > g[v]:
                return True
            if marks[_WALK, y] != wst and marks[_BFS, y] != bst:
                marks[_BFS, y] = bst
                queue[tail] = y
                tail += 1
    return False


@njit(cache=True)
def _exact_spur(s, d, bound, net, dist, marks, rst, link_mark, lst, ws):  # type: ignore[no-untyped-def]
    """The cell's least spur by (cost, link sequence), if its cost is at most ``bound``:
    A*, then the greedy smallest-index walk through the shortest-path subgraph (a zero-cost
    step is taken only if the walk can still be completed loopless). Returns the number of
    links written to the spur buffer (0: none)."""
    stamps, g, hkeys, hvals, spur, queue, stack = ws[2], ws[3], ws[4], ws[5], ws[6], ws[7], ws[8]
    lto, cost, out_start, out_link = net[1], net[2], net[3], net[4]
    sst = _new_stamp(stamps)
    if _astar(s, d, bound, net, dist, marks, rst, sst, link_mark, lst, g, hkeys, hvals) == _INF:
        return 0
    ost = _new_stamp(stamps)
    _mark_shortest(s, d, net, marks, sst, ost, link_mark, lst, g, stack)
    wst = _new_stamp(stamps)
    marks[_WALK, s] = wst
    u = s
    n = 0
    while u != d:
        chosen = -1
        for t in range(out_start[u], out_start[u + 1]):
            e = out_link[t]
            v = lto[e]
            if (u == s and link_mark[e] == lst) or marks[_ON, v] != ost \
                    or marks[_WALK, v] == wst or g[u] + cost[e] != g[v]:
                continue
            if cost[e] > 0 or _plateau_exit(v, d, net, marks, ost, wst, _new_stamp(stamps), g,
                                            queue):
                chosen = e
                break
        if chosen < 0:  # u always lies on a loopless shortest completion
            raise RuntimeError("k_shortest_paths: lost the shortest-path subgraph (a bug)")
        spur[n] = chosen
        n += 1
        u = lto[chosen]
        marks[_WALK, u] = wst
    return n


@njit(cache=True)
def _topk_insert(topk, x):  # type: ignore[no-untyped-def]
    """Keeps ``topk`` the sorted k smallest costs seen."""
    k = topk.shape[0]
    if not x < topk[k - 1]:
        return
    i = k - 1
    while i > 0 and topk[i - 1] > x:
        topk[i] = topk[i - 1]
        i -= 1
    topk[i] = x


@njit(cache=True)
def _entry_less(b_int, b_key, i, j, pool):  # type: ignore[no-untyped-def]
    """Candidate order: by cost, then link sequence. A pending cell's key is a lower bound on
    its least path's (cost, sequence), so where that bound's sequence is a prefix of an
    exact path's, the pending cell comes first (its least path may be smaller)."""
    if b_key[i] != b_key[j]:
        return b_key[i] < b_key[j]
    oi, li, fi = b_int[i, _OFF], b_int[i, _LEN], b_int[i, _FIRST]
    oj, lj, fj = b_int[j, _OFF], b_int[j, _LEN], b_int[j, _FIRST]
    ni = li + 1 if fi >= 0 else li
    nj = lj + 1 if fj >= 0 else lj
    for t in range(min(ni, nj)):
        xi = pool[oi + t] if t < li else fi
        xj = pool[oj + t] if t < lj else fj
        if xi != xj:
            return xi < xj
    if (b_int[i, _KIND] == _PENDING) != (b_int[j, _KIND] == _PENDING):
        return b_int[i, _KIND] == _PENDING
    return ni < nj


@njit(cache=True)
def _shares_prefix(pool, a_int, b, qoff, j):  # type: ignore[no-untyped-def]
    """Whether accepted path ``b`` starts with the ``j`` links at ``pool[qoff:]`` and goes on."""
    if a_int[b, _A_LEN] <= j:
        return False
    boff = a_int[b, _A_OFF]
    for t in range(j):
        if pool[boff + t] != pool[qoff + t]:
            return False
    return True


@njit(cache=True)
def _mark_root(o, pool, qoff, j, lto, cost, marks, rst):  # type: ignore[no-untyped-def]
    """Blocks the first ``j + 1`` nodes of the path at ``pool[qoff:]`` (its root and the spur
    node); returns the spur node and the root's cost."""
    marks[_ROOT, o] = rst
    node = o
    c = np.int64(0)
    for t in range(j):
        e = pool[qoff + t]
        c += cost[e]
        node = lto[e]
        marks[_ROOT, node] = rst
    return node, c


@njit(cache=True)
def _append_path(pool, npool, qoff, j, spur, n, cost):  # type: ignore[no-untyped-def]
    """Appends the root ``pool[qoff:qoff + j]`` plus ``spur[:n]``; returns the pool, its new
    size and the path's cost."""
    pool = _grow1(pool, npool + j + n)
    for t in range(j):
        pool[npool + t] = pool[qoff + t]
    for t in range(n):
        pool[npool + j + t] = spur[t]
    c = np.int64(0)
    for t in range(j + n):
        c += cost[pool[npool + t]]
    return pool, npool + j + n, c


@njit(cache=True)
def _add_entry(b_int, b_key, nb, kind, parent, spur_j, off, length, first, key):  # type: ignore[no-untyped-def]
    """Adds a candidate: an exact path (``off``, ``length`` in the pool, cost ``key``) or a
    pending cell (deviation of accepted path ``parent`` at node ``spur_j``, root at ``off``
    of ``length == spur_j`` links, smallest possible first link ``first``, bound ``key``)."""
    b_int = _grow2(b_int, nb + 1)
    b_key = _grow1(b_key, nb + 1)
    b_int[nb, _KIND] = kind
    b_int[nb, _PARENT] = parent
    b_int[nb, _SPUR] = spur_j
    b_int[nb, _OFF] = off
    b_int[nb, _LEN] = length
    b_int[nb, _FIRST] = first
    b_key[nb] = key
    return b_int, b_key, nb + 1


@njit(cache=True)
def _add_path(a, j, qoff, n, pool, npool, b_int, b_key, nb, topk, cost, spur):  # type: ignore[no-untyped-def]
    """Adds the exact candidate: the first ``j`` links of accepted path ``a`` plus ``spur[:n]``."""
    pool, npool, pc = _append_path(pool, npool, qoff, j, spur, n, cost)
    b_int, b_key, nb = _add_entry(b_int, b_key, nb, np.int64(_EXACT), a, j, npool - j - n,
                                  j + n, np.int64(-1), pc)
    _topk_insert(topk, pc)
    return pool, npool, b_int, b_key, nb


@njit(cache=True)
def _add_cell(a, j, qoff, root, lb, n, pool, npool, b_int, b_key, nb, topk, cost, spur):  # type: ignore[no-untyped-def]
    """Adds the cell deviating from accepted path ``a`` (-1: the whole path space) at node
    ``j``: exact when the tree gave its least spur (``n > 0``), else pending with bound
    ``root + lb``; dropped when it cannot reach the k-th best cost seen."""
    if lb == _INF or root + lb > topk[topk.shape[0] - 1]:
        return pool, npool, b_int, b_key, nb
    if n == 0:
        # spur[0]: the smallest-index first link attaining the bound (set by _tree_spur)
        b_int, b_key, nb = _add_entry(b_int, b_key, nb, np.int64(_PENDING), a, j, qoff, j,
                                      spur[0], root + lb)
        return pool, npool, b_int, b_key, nb
    return _add_path(a, j, qoff, n, pool, npool, b_int, b_key, nb, topk, cost, spur)


@njit(cache=True)
def _expand(a, o, d, net, tree, ws, pool, npool, a_int, na, b_int, b_key, nb, topk):  # type: ignore[no-untyped-def]
    """Cells deviating from accepted path ``a`` at each node from its deviation node on.

    The cell at node ``j``: paths with the first ``j`` links of ``a`` that then leave by a link
    no accepted path with that root took, and never revisit the root.
    """
    lto, cost = net[1], net[2]
    dist, nxt = tree
    marks, link_mark, stamps, spur = ws[0], ws[1], ws[2], ws[6]
    qoff = a_int[a, _A_OFF]
    m = a_int[a, _A_LEN]
    dev = a_int[a, _A_DEV]
    rst = _new_stamp(stamps)
    s, root = _mark_root(o, pool, qoff, dev, lto, cost, marks, rst)
    share = np.empty(na, np.int64)  # accepted paths with the current root
    ns = 0
    for b in range(na):
        if _shares_prefix(pool, a_int, b, qoff, dev):
            share[ns] = b
            ns += 1
    for j in range(dev, m):
        lst = _new_stamp(stamps)
        for t in range(ns):
            link_mark[pool[a_int[share[t], _A_OFF] + j]] = lst
        lb, n = _tree_spur(s, d, net, dist, nxt, marks, rst, link_mark, lst, _new_stamp(stamps),
                           spur)
        pool, npool, b_int, b_key, nb = _add_cell(a, j, qoff, root, lb, n, pool, npool, b_int,
                                                  b_key, nb, topk, cost, spur)
        e = pool[qoff + j]
        keep = 0
        for t in range(ns):
            if pool[a_int[share[t], _A_OFF] + j] == e:
                share[keep] = share[t]
                keep += 1
        ns = keep
        root += cost[e]
        s = lto[e]
        marks[_ROOT, s] = rst
    return pool, npool, b_int, b_key, nb


@njit(cache=True)
def _resolve(a, j, o, d, net, tree, ws, pool, npool, a_int, na, b_int, b_key, nb, topk):  # type: ignore[no-untyped-def]
    """Solves a pending cell exactly; adds its least path if it can still be among the k best.

    The forbidden links are recomputed from the accepted paths with the root: besides the
    path that created the cell, only paths of this cell or of deeper ones can share the root,
    and those leave it by already forbidden links, so the set is the one the cell had.
    """
    lto, cost = net[1], net[2]
    marks, link_mark, stamps, spur = ws[0], ws[1], ws[2], ws[6]
    qoff = a_int[a, _A_OFF] if a >= 0 else 0
    rst = _new_stamp(stamps)
    s, root = _mark_root(o, pool, qoff, j, lto, cost, marks, rst)
    lst = _new_stamp(stamps)
    for b in range(na):
        if _shares_prefix(pool, a_int, b, qoff, j):
            link_mark[pool[a_int[b, _A_OFF] + j]] = lst
    kth = topk[topk.shape[0] - 1]
    bound = kth - root if kth != _INF else _INF
    n = _exact_spur(s, d, bound, net, tree[0], marks, rst, link_mark, lst, ws)
    if n == 0:
        return pool, npool, b_int, b_key, nb
    return _add_path(a, j, qoff, n, pool, npool, b_int, b_key, nb, topk, cost, spur)


@njit(cache=True)
def _yen_od(o, d, k, net, tree, ws):  # type: ignore[no-untyped-def]
    """The k least paths of one OD pair (``o != d``, ``d`` reachable from ``o``) by (cost,
    link sequence). Returns the path pool, the accepted paths' table (in that order) and
    their number."""
    marks, link_mark, stamps, spur = ws[0], ws[1], ws[2], ws[6]
    pool = np.empty(256, np.int64)
    a_int = np.empty((max(k, 1), 3), np.int64)
    b_int = np.empty((64, _NCOL), np.int64)
    b_key = np.empty(64, np.int64)
    topk = np.full(k, _INF, np.int64)
    rst = _new_stamp(stamps)
    marks[_ROOT, o] = rst
    lb, n = _tree_spur(o, d, net, tree[0], tree[1], marks, rst, link_mark, _new_stamp(stamps),
                       _new_stamp(stamps), spur)
    pool, npool, b_int, b_key, nb = _add_cell(np.int64(-1), np.int64(0), np.int64(0),
                                              np.int64(0), lb, n, pool, np.int64(0), b_int,
                                              b_key, np.int64(0), topk, net[2], spur)
    na = np.int64(0)
    while na < k and nb > 0:
        ib = np.int64(0)
        for t in range(1, nb):
            if _entry_less(b_int, b_key, t, ib, pool):
                ib = np.int64(t)
        kind, parent, spur_j = b_int[ib, _KIND], b_int[ib, _PARENT], b_int[ib, _SPUR]
        off, length = b_int[ib, _OFF], b_int[ib, _LEN]
        nb -= 1
        for c in range(_NCOL):
            b_int[ib, c] = b_int[nb, c]
        b_key[ib] = b_key[nb]
        if kind == _PENDING:
            pool, npool, b_int, b_key, nb = _resolve(parent, spur_j, o, d, net, tree, ws, pool,
                                                     npool, a_int, na, b_int, b_key, nb, topk)
            continue
        a_int[na, _A_OFF] = off
        a_int[na, _A_LEN] = length
        a_int[na, _A_DEV] = spur_j
        na += 1
        if na < k:
            pool, npool, b_int, b_key, nb = _expand(na - 1, o, d, net, tree, ws, pool, npool,
                                                    a_int, na, b_int, b_key, nb, topk)
    return pool, a_int, na


@njit(cache=True)
def solve(net, cost_s, od_origin, od_dest, od_order, k):  # type: ignore[no-untyped-def]
    """All OD pairs, one destination at a time (``od_order`` groups them by destination).
    Returns per path (in processing order) its OD, length and cost [s], and all links."""
    num_nodes = net[3].shape[0] - 1
    num_links = net[0].shape[0]
    dist = np.empty(num_nodes, np.int64)
    nxt = np.empty(num_nodes, np.int64)
    settled = np.empty(num_nodes, np.bool_)
    hkeys = np.empty(num_links + 2, np.int64)
    hvals = np.empty(num_links + 2, np.int64)
    ws = (np.zeros((6, num_nodes), np.int64), np.zeros(num_links, np.int64),
          np.zeros(1, np.int64), np.empty(num_nodes, np.int64), hkeys, hvals,
          np.empty(num_nodes + 1, np.int64), np.empty(num_nodes + 1, np.int64),
          np.empty(num_nodes + 1, np.int64))
    out_od = np.empty(1024, np.int64)
    out_len = np.empty(1024, np.int64)
    out_cost = np.empty(1024, np.float64)
    out_links = np.empty(8192, np.int64)
    n_paths = 0
    n_links = 0
    current = -1
    for t in range(od_order.shape[0]):
        w = od_order[t]
        d = od_dest[w]
        o = od_origin[w]
        if d != current:
            _reverse_tree(d, net, dist, nxt, settled, hkeys, hvals)
            current = d
        if o == d or dist[o] == _INF:
            continue
        pool, a_int, na = _yen_od(o, d, k, net, (dist, nxt), ws)
        out_od = _grow1(out_od, n_paths + na)
        out_len = _grow1(out_len, n_paths + na)
        out_cost = _grow1(out_cost, n_paths + na)
        for x in range(na):
            off, length = a_int[x, _A_OFF], a_int[x, _A_LEN]
            out_links = _grow1(out_links, n_links + length)
            c = 0.0
            for i in range(length):
                out_links[n_links + i] = pool[off + i]
                c += cost_s[pool[off + i]]
            n_links += length
            out_od[n_paths] = w
            out_len[n_paths] = length
            out_cost[n_paths] = c
            n_paths += 1
    return out_od[:n_paths], out_len[:n_paths], out_cost[:n_paths], out_links[:n_links]
