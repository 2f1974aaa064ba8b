"""``radioshear demo``: the main job on small defaults (``make demo``)."""

from __future__ import annotations

from pathlib import Path

from .args import command, int_arg

__all__ = ["add_parsers"]


def add_parsers(sub) -> None:
    """Register ``demo``."""
    d = command(sub, "demo", _demo, help="the main job on small defaults")
    d.add_argument("--out", default="demo-output", help="output directory (demo-output)")
    d.add_argument("--n", type=int_arg(1), default=24)
    d.add_argument("--seed", type=int_arg(0), default=2026)


def _demo(a) -> int:
    from .. import plotting
    from ..methods import available_methods
    from ..pipeline import BenchRun, SimulationRun, simulate_dataset
    from ..pipeline.bench import run_bench

    out = Path(a.out)
    ds = simulate_dataset(SimulationRun(out=out / "dataset", n=a.n, seed=a.seed, shard_size=8))
    shown = [ds.observation(i, visibilities=True) for i in range(min(3, ds.n_sources))]
    fig = plotting.plot_overview(shown, out / "demo-overview.png")
    fig1 = plotting.plot_uv(shown[0], out / "demo-fig1-uv-psf.png")
    print(f"simulated {ds.n_sources} sources, {shown[0].visibilities.n_visibilities:,} "
          f"visibilities each; pixel noise {shown[0].noise_rms * 1e6:.3f} µJy/beam "
          f"(source 0)")
    summary = run_bench(BenchRun(data=ds.root, methods=tuple(available_methods()),
                                 out=out / "bench"))
    print((out / "bench" / "table1.md").read_text("utf-8"), end="")
    print(f"wrote {fig}\nwrote {fig1}\nwrote {out / 'bench' / 'fig4_residuals.png'}\n"
          f"wrote {out / 'bench' / 'bench.json'} ({summary['n_sources']} sources)")
    return 0
