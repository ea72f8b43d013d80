"""Route choice in the kernel's lane blocks (paper eqs. 5-7, docs/model.md): path latencies, the
per-OD log-space share update, and the origin entry shares and node split ratios that follow
from the shares. Inlined into :func:`headway.core.engine.kernel.simulate_kernel`."""

from __future__ import annotations

from numba import njit

from headway.core.engine import layout as lay
from headway.core.engine import ops
from headway.core.engine.ops import (
    carve,
    copy_lanes,
    fill_lanes,
    maximum,
    row_sum_lanes,
    segment_sums_lanes,
)

__all__ = ["path_latency", "path_latency_row", "route_choice_step", "route_update",
           "route_weights", "same_classes"]

_LOG_SHARE_ZERO = -300.0
_SHARE_FLOOR = 5.148200222412013e-131  # exp(-300): the smallest split weight of a path


@njit(cache=True, error_model="numpy", inline="always")
def route_weights(sh, has_class, same, same_weights, od_f, ix, split, eshare, row, init, n):
    """From the route shares ``sh`` (2, P, lanes): ``eshare`` (2, E, .), the share of each
    origin entry in its OD's demand, and ``split`` (2, TE, .), the node split ratios. With
    ``same`` (both classes' shares equal), the AV entry shares serve the humans too; if also
    ``same_weights`` (the classes' split weights ω are proportional: the same ratios in exact
    arithmetic), so do the AV splits (the same numbers, computed once).

    Only LD entries with two or more turn entries have ratios to compute (``split_ld``); a
    turn entry that is its LD entry's only one has ratio 1, set where ``init`` (a lane block's
    first call: nothing else writes these rows). ``row`` is a (lanes,) scratch row.

    A share of 0 (below e^-300: see :func:`route_update`) carries no demand; as a split
    weight it counts as e^-300, which keeps every LD entry's weights positive normal numbers.
    """
    path_od, path_entry = ix.path_od, ix.path_entry
    path_te_start, path_te = ix.path_split_te_start, ix.path_split_te
    split_ld, ld_te = ix.split_ld, ix.ld_te_start
    P = path_od.shape[0]
    for c in range(2):
        if not has_class[c]:
            continue
        sp = split[c]
        if init:
            for te in ix.te_unsplit:
                sp[te, :n] = 1.0
        reuse = same and c == 1
        if reuse:
            copy_lanes(eshare[0], eshare[1], n)
        else:
            fill_lanes(eshare[c], 0.0, n)
        for g in split_ld:
            for te in range(ld_te[g], ld_te[g + 1]):
                if reuse and same_weights:
                    sp[te, :n] = split[0, te, :n]
                else:
                    sp[te, :n] = 0.0
        if reuse and same_weights:
            continue
        es = eshare[c]
        shc = sh[c]
        for p in range(P):
            if not reuse:
                e = path_entry[p]
                for j in range(n):
                    es[e, j] += shc[p, j]
            wgt = od_f[2 + c, path_od[p]]
            k0, k1 = path_te_start[p], path_te_start[p + 1]
            if k1 == k0:
                continue
            for j in range(n):
                row[j] = wgt * maximum(shc[p, j], _SHARE_FLOOR)
            for k in range(k0, k1):
                te = path_te[k]
                for j in range(n):
                    sp[te, j] += row[j]
        for g in split_ld:
            a, b = ld_te[g], ld_te[g + 1]
            if b - a == 2:  # the most common case, in one pass
                for j in range(n):
                    r = 1.0 / (sp[a, j] + sp[a + 1, j])
                    sp[a, j] *= r
                    sp[a + 1, j] *= r
                continue
            row_sum_lanes(sp, a, b, row, n)
            for j in range(n):
                row[j] = 1.0 / row[j]
            for te in range(a, b):
                for j in range(n):
                    sp[te, j] *= row[j]


@njit(cache=True, inline="always")
def same_classes(a, has_class, mu, n):
    """Whether both classes are present with the same rationality and the same rows of ``a``
    (log shares or shares, (2, P, lanes)) in every lane of the block: then their route-choice
    numbers are the same, computed once."""
    if not (has_class[0] and has_class[1]) or mu[0] != mu[1]:
        return False
    differ = 0
    for p in range(a.shape[1]):
        for j in range(n):
            differ += a[0, p, j] != a[1, p, j]
    return differ == 0


@njit(cache=True, error_model="numpy", inline="always")
def route_update(lss_c, lsn_c, shs_c, shn_c, link_lat, path_link_start, path_links, m,
                  od_path, path_od, do_update, x, term, peak, total, log_total, scratch, n):
    """Paper eqs. 5-7 for one class in log space, per OD: ``lsn = x - logsumexp_OD(x)`` with
    ``x = lss - m l_p`` (m = mu times the update interval, l_p the sum of the path's link
    latencies ``link_lat``, eq. 5), and the shares ``shn = exp(x - max) / Σ exp(x - max)``
    from the same exponentials (0 where ``lsn`` is below -300: such a share carries less than
    1e-130 of the demand, and keeping it out keeps denormal numbers out of the state), in
    lanes where ``do_update``; the others keep ``lss`` and ``shs``.

    One pass per OD computes the path latencies (:func:`path_latency_row`), x and the OD's maximum while its rows are in
    cache; the exponentials and logarithms then run as flat loops over whole (rows, lanes)
    blocks, also over lanes beyond ``n`` (which hold finite values of an earlier block): one
    long SIMD loop instead of many short ones."""
    P, C = x.shape
    W = od_path.shape[0] - 1
    for w in range(W):
        a, b = od_path[w], od_path[w + 1]
        for p in range(a, b):
            path_latency_row(link_lat, path_link_start, path_links, p, x[p], C)
            for j in range(C):
                x[p, j] = lss_c[p, j] - m * x[p, j]
            if p == a:
                for j in range(C):
                    peak[w, j] = x[p, j]
            else:
                for j in range(C):
                    peak[w, j] = maximum(peak[w, j], x[p, j])
        for p in range(a, b):
            for j in range(C):
                term[p, j] = x[p, j] - peak[w, j]
    term_flat = carve(term, 0, (P * C,))
    ops.exp_lanes(term_flat, term_flat, scratch, P * C)
    segment_sums_lanes(term, od_path, total, C)
    # total is in [1, paths of the OD]: the maximum contributes exactly 1.
    ops.log_lanes(carve(total, 0, (W * C,)), carve(log_total, 0, (W * C,)), scratch, W * C)
    for w in range(W):
        for j in range(C):
            peak[w, j] += log_total[w, j]
            total[w, j] = 1.0 / total[w, j]
    for p in range(P):
        w = path_od[p]
        for j in range(n):
            up = do_update[j] > 0.0
            ls_new = x[p, j] - peak[w, j]
            lsn_c[p, j] = ls_new if up else lss_c[p, j]
        for j in range(n):
            up = do_update[j] > 0.0
            ls_new = x[p, j] - peak[w, j]
            share = term[p, j] * total[w, j] if ls_new > _LOG_SHARE_ZERO else 0.0
            shn_c[p, j] = share if up else shs_c[p, j]


@njit(cache=True, error_model="numpy", inline="always")
def path_latency_row(link_lat, path_link_start, path_links, p, out, n):
    """Paper eq. 5 for path ``p``: ``out[:n]`` = the sum of its links' latencies ``link_lat``
    (rows, lanes) [s], in the order of its links (the one place where it is computed)."""
    a, b = path_link_start[p], path_link_start[p + 1]
    first = path_links[a]
    for j in range(n):
        out[j] = link_lat[first, j]
    for k in range(a + 1, b):
        li = path_links[k]
        for j in range(n):
            out[j] += link_lat[li, j]


@njit(cache=True, error_model="numpy", inline="always")
def path_latency(link_lat, path_link_start, path_links, path_lat, n):
    """Paper eq. 5 for every path: ``path_lat`` (P, lanes) [s] (:func:`path_latency_row`)."""
    for p in range(path_link_start.shape[0] - 1):
        path_latency_row(link_lat, path_link_start, path_links, p, path_lat[p], n)


@njit(cache=True, error_model="numpy", inline="always")
def route_choice_step(cst, ix, wk, lss, lsn, shs, shn, any_update, need_lat, paths, n):
    """Step 7 of the kernel: the link latencies (the sums of their cells', eq. 4) where needed,
    the path latencies ``wk.path_lat`` (eq. 5) where ``paths`` (recorded), and where any lane
    updates (``any_update``), the log shares and shares of each present class into ``lsn``
    and ``shn`` (eqs. 6-7, :func:`route_update`; lanes without an update keep theirs). The
    link latencies are summed over all lanes of the block (see :func:`route_update`).
    Returns whether both classes had the same inputs (their numbers then computed once)."""
    if need_lat:
        segment_sums_lanes(wk.cell_o[lay.O_LAT], ix.link_first_cell, wk.link_lat,
                           wk.link_lat.shape[1])
    if paths:
        path_latency(wk.link_lat, ix.path_link_start, ix.path_links, wk.path_lat, n)
    if any_update == 0:
        return False
    has_class, mu = cst.has_class, cst.mu
    same = same_classes(lss, has_class, mu, n)
    for c in range(2):
        if not has_class[c]:
            copy_lanes(lss[c], lsn[c], n)
            copy_lanes(shs[c], shn[c], n)
            continue
        if same and c == 1:  # the same inputs: the same numbers
            copy_lanes(lsn[0], lsn[1], n)
            copy_lanes(shn[0], shn[1], n)
            continue
        route_update(lss[c], lsn[c], shs[c], shn[c], wk.link_lat, ix.path_link_start,
                     ix.path_links, mu[c] * cst.update_every, ix.od_path_start, ix.path_od,
                     wk.do_update, wk.log_tmp, wk.share, wk.od_sums[0], wk.od_sums[1],
                     wk.od_sums[2], wk.flat_scratch, n)
    return same
