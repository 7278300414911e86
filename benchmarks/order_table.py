"""Slab tables from the rendered orders of conservative slabs (harness.render.order_table).

Run: nice -n 10 python benchmarks/order_table.py [--g 0.5] [--n-tau 16] [--albedos 1000]
     [--skip hemispherical,nadir,albedos] [--baseline] [--forward-quality]

From an empty render cache (a temporary ``POVLEAF_CACHE``), at one g:

* hemispherical: ``OrderTable.build(g, n_tau)`` (the conservative slabs at the tau
  nodes of ``harness.physics.slab_table.table_nodes``) and
  ``RenderedSlabTable.from_orders`` (16 x 12 nodes, no render): build time, and the
  nodes against adding-doubling (iadpython, 32 points) with the MPE tail and with a
  one-geometric-series tail;
* nadir: ``OrderTable.build(g, tau=TABLE_TAU, detector="nadir")`` (the reproduction
  table's 10 tau nodes) and its 10 x 9 nodes: build time, and the nodes against
  nadir adding-doubling where that converges;
* albedos: one slab (tau 5) rendered directly at albedo 0.9 from an empty cache,
  against its conservative slab rendered once and ``--albedos`` albedos summed;
* the spline in ln tau* (no render): adding-doubling through the table's tau nodes
  against adding-doubling at the midpoints and at the tau* that the table's nodes
  read (``tau (1 - omega f)``), the interpolation error of a function as smooth as
  the order sums;
* ``--forward-quality``: the order tables with the forward model's discretisation
  (``OrdersQuality(max_orders=200)``: 48 height nodes, 96 above tau* 8) instead of
  :data:`harness.render.order_table.ORDER_TABLE_QUALITY`, the baseline's;
* ``--baseline``: the same tables rendered albedo by albedo as before, from an empty
  cache: ``RenderedSlabTable.build(g)`` (192 slabs) and the nadir table's 90 slabs at
  that g (``rendered_values``, as ``TabulatedModel.build`` renders them).

Not a timed test: it prints wall and CPU times (this process and its POV-Ray
processes) on whatever machine it runs on, with the load average.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
from scipy.interpolate import CubicSpline

sys.path.insert(0, str(Path(__file__).resolve().parent))
from peak_memory import PeakMemory  # noqa: E402

from harness.model.params import LeafParams  # noqa: E402
from harness.physics.adding_doubling import index_matched_fluxes, slab_nadir_adding_doubling  # noqa: E402
from harness.physics.slab_table import table_nodes  # noqa: E402
from harness.render.cache import RenderCache  # noqa: E402
from harness.render.multiple_scattering import OrdersQuality, successive_orders  # noqa: E402
from harness.physics.phase import delta_m_fraction  # noqa: E402
from harness.render.order_table import ORDER_TABLE_QUALITY, OrderTable, order_sum, scaled_variables  # noqa: E402
from harness.render.slab_table import RenderedSlabTable  # noqa: E402
from harness.render.tabulated import TABLE_TAU, TABLE_U, rendered_values  # noqa: E402


def cpu_seconds() -> float:
    """CPU time (user + system, s) of this process, its reaped children and its live
    descendants (the render server's POV-Ray processes live on between renders): wall
    time on a shared machine depends on the other load, CPU time does not."""
    me = psutil.Process()
    times = me.cpu_times()
    total = times.user + times.system + times.children_user + times.children_system
    for child in me.children(recursive=True):
        try:
            t = child.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def load() -> str:
    return "load average %.1f" % os.getloadavg()[0]


def worst(label: str, error: np.ndarray, tau: np.ndarray, albedo: np.ndarray) -> None:
    """Print the largest |error| over finite entries and where it is."""
    finite = np.isfinite(error)
    i = np.flatnonzero(finite)[np.argmax(np.abs(error[finite]))]
    print(f"  {label}: max |error| {abs(error[i]):.4f} (tau {tau[i]:.3g}, albedo {albedo[i]:.4g}; "
          f"{int(finite.sum())} nodes)")


def hemispherical(g: float, n_tau: int, cache: RenderCache, quality: OrdersQuality) -> None:
    start, cpu = time.perf_counter(), cpu_seconds()
    orders = OrderTable.build(g, n_tau, quality=quality, cache=cache)
    built, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    start = time.perf_counter()
    table = RenderedSlabTable.from_orders(orders)
    nodes_s = time.perf_counter() - start
    print(f"hemispherical, g {g}: {orders.tau_star.size} conservative slabs, {orders.renders} renders, "
          f"orders {orders.orders.min()}-{orders.orders.max()}, max truncation {orders.truncation.max():.1e}: "
          f"{built:.1f} s wall, {cpu:.0f} s CPU ({load()}); RenderedSlabTable.from_orders (16 x 12 nodes, "
          f"no render): {nodes_s:.2f} s")
    log_tau, u = table_nodes(n_tau, 12)
    tt, uu = (a.ravel() for a in np.meshgrid(np.exp(log_tau), u, indexing="ij"))
    albedo = 1.0 - uu**2
    ad = index_matched_fluxes(g, tt, albedo)
    nodes = table.nodes.reshape(-1, 4)
    for name, col in (("R", 0), ("diffuse T", 1)):
        worst(f"{name} vs adding-doubling", nodes[:, col] - (ad[:, col] - (np.exp(-tt) if col else 0)), tt, albedo)
    geometric = orders.slab(tt, albedo, tail="geometric")
    worst("R, one-geometric-series tail", geometric.reflectance - ad[:, 0], tt, albedo)
    worst("diffuse T, one-geometric-series tail", geometric.transmittance - ad[:, 1] + np.exp(-tt), tt, albedo)


def nadir(g: float, cache: RenderCache, quality: OrdersQuality) -> None:
    start, cpu = time.perf_counter(), cpu_seconds()
    orders = OrderTable.build(g, tau=TABLE_TAU, detector="nadir", quality=quality, cache=cache)
    built, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    tt, uu = (a.ravel() for a in np.meshgrid(TABLE_TAU, TABLE_U, indexing="ij"))
    albedo = 1.0 - uu**2
    values = orders.slab(tt, albedo)
    print(f"nadir, g {g}: {orders.tau_star.size} conservative slabs + 1 first-order render, {orders.renders} renders, "
          f"orders {orders.orders.min()}-{orders.orders.max()}: {built:.1f} s wall, {cpu:.0f} s CPU ({load()}) for "
          f"{tt.size} nodes")
    ad = slab_nadir_adding_doubling(LeafParams(tt * (1 - albedo), tt * albedo, g))
    worst("nadir R vs adding-doubling", values.reflectance - ad.reflectance, tt, albedo)
    worst("nadir T vs adding-doubling", values.transmittance - ad.transmittance, tt, albedo)


def albedos(g: float, count: int) -> None:
    tau, omega = 5.0, 0.9
    with tempfile.TemporaryDirectory() as one:
        start = time.perf_counter()
        direct = successive_orders(LeafParams(tau * (1 - omega), tau * omega, g), ORDER_TABLE_QUALITY,
                                   cache=RenderCache(one))
        direct_s = time.perf_counter() - start
    q = ORDER_TABLE_QUALITY
    f = delta_m_fraction(g, 2 * (q.forward_streams if g >= q.forward_g else q.streams))
    conservative = tau * (1 - omega * f) / (1 - f)  # the same tau* at albedo 1
    with tempfile.TemporaryDirectory() as other:
        start = time.perf_counter()
        run = successive_orders(LeafParams(0.0, conservative, g), ORDER_TABLE_QUALITY, cache=RenderCache(other),
                                keep_orders=True)
        rendered_s = time.perf_counter() - start
    k = int(run.orders[0])
    start = time.perf_counter()
    sums = [order_sum(run.krylov[0, : k + 1, : k + 1], run.order_exits[:k, 0], w) for w in np.linspace(0, 1, count)]
    summed_s = time.perf_counter() - start
    omega_star = float(scaled_variables(tau, omega, f)[1])
    check = order_sum(run.krylov[0, : k + 1, : k + 1], run.order_exits[:k, 0], omega_star)[2:]
    check[1] += float(np.exp(-scaled_variables(tau, omega, f)[0]) - np.exp(-tau))  # the delta peak's gain
    print(f"albedos, tau {tau}, g {g}: one direct render at albedo {omega}: {direct_s:.1f} s "
          f"({direct.orders[0]} orders); the conservative slab: {rendered_s:.1f} s ({k} orders), then {count} albedos "
          f"in {summed_s:.2f} s ({len(sums)} sums); at albedo {omega} the sum differs from the direct render by "
          f"{abs(check[0] - direct.hemispherical.reflectance[0]):.1e} (R), "
          f"{abs(check[1] - direct.hemispherical.transmittance[0]):.1e} (T)")


def spline_error(g: float, n_tau: int) -> None:
    log_tau, u = table_nodes(n_tau, 12)
    q = ORDER_TABLE_QUALITY
    f = delta_m_fraction(g, 2 * (q.forward_streams if g >= q.forward_g else q.streams))
    mid = 0.5 * (log_tau[1:] + log_tau[:-1])

    def diffuse(tau, w):
        values = index_matched_fluxes(g, tau, np.full(tau.size, w))[:, [0, 1]]
        values[:, 1] -= np.exp(-tau)
        return values

    errors, read = [], []
    for w in 1.0 - u[:-1] ** 2:
        spline = CubicSpline(log_tau, diffuse(np.exp(log_tau), w), axis=0)
        errors.append(np.abs(spline(mid) - diffuse(np.exp(mid), w)).max(axis=0))
        tau_star = scaled_variables(np.exp(log_tau), w, f)[0]
        read.append(np.abs(spline(np.log(tau_star)) - diffuse(tau_star, w)).max(axis=0))
    errors, read = np.array(errors), np.array(read)
    print(f"spline in ln tau through {n_tau} nodes (adding-doubling, g {g}, 11 albedos): at the midpoints "
          f"max |error| R {errors[:, 0].max():.1e}, diffuse T {errors[:, 1].max():.1e}; at the nodes' tau* "
          f"(f {f:.2g}) R {read[:, 0].max():.1e}, diffuse T {read[:, 1].max():.1e}")


def baseline(g: float, n_tau: int, root: Path) -> None:
    start, cpu = time.perf_counter(), cpu_seconds()
    RenderedSlabTable.build(g, n_tau, cache=RenderCache(root / "baseline-hemispherical"))
    hemispherical_s, hemispherical_cpu = time.perf_counter() - start, cpu_seconds() - cpu
    tt, uu = (a.ravel() for a in np.meshgrid(TABLE_TAU, TABLE_U, indexing="ij"))
    albedo = 1.0 - uu**2
    start, cpu = time.perf_counter(), cpu_seconds()
    rendered_values(LeafParams(tt * (1 - albedo), tt * albedo, g), "multiple", "nadir",
                    cache=RenderCache(root / "baseline-nadir"))
    nadir_s, nadir_cpu = time.perf_counter() - start, cpu_seconds() - cpu
    print(f"baseline, albedo by albedo: RenderedSlabTable.build ({n_tau * 12} slabs) {hemispherical_s:.1f} s wall, "
          f"{hemispherical_cpu:.0f} s CPU; nadir table at one g ({tt.size} slabs) {nadir_s:.1f} s wall, "
          f"{nadir_cpu:.0f} s CPU ({load()})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--g", type=float, default=0.5)
    parser.add_argument("--n-tau", type=int, default=16)
    parser.add_argument("--albedos", type=int, default=1000)
    parser.add_argument("--skip", default="", help="comma-separated parts to leave out")
    parser.add_argument("--baseline", action="store_true", help="also the tables rendered albedo by albedo")
    parser.add_argument("--forward-quality", action="store_true", help="the forward model's discretisation")
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    quality = OrdersQuality(max_orders=200) if args.forward_quality else ORDER_TABLE_QUALITY
    print(f"{platform.node()} ({os.cpu_count()} CPUs), {time.strftime('%Y-%m-%d')}")
    with tempfile.TemporaryDirectory() as cache_dir, PeakMemory() as memory:
        os.environ["POVLEAF_CACHE"] = cache_dir  # an empty cache for every part
        if "hemispherical" not in skip:
            hemispherical(args.g, args.n_tau, RenderCache(Path(cache_dir) / "hemispherical"), quality)
        if "nadir" not in skip:
            nadir(args.g, RenderCache(Path(cache_dir) / "nadir"), quality)
        if "albedos" not in skip:
            albedos(args.g, args.albedos)
        spline_error(args.g, args.n_tau)
        if args.baseline:
            baseline(args.g, args.n_tau, Path(cache_dir))
    print(f"peak RSS (this process and its POV-Ray children): {memory.peak_mib:.0f} MiB")


if __name__ == "__main__":
    main()
