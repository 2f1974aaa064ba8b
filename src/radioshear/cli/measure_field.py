"""``measure FIELD.ms --methods ... --catalog CAT | --detect --out SHAPES``: every source of
a field with every method (:mod:`radioshear.pipeline.field_measure`: checkpointed in a work
directory, resumable, Dask-parallel over sources for the image methods)."""

from __future__ import annotations

from pathlib import Path

from .args import add_execution, int_arg, load_config

__all__ = ["measure_field", "field_args"]


def field_args(m) -> None:
    """``measure``'s options for a field: lensfit's separation, the work directory,
    chunks and the execution (``--workers``, ``--scheduler``, ``--no-progress``)."""
    m.add_argument("--lensfit-separation", choices=("subtract", "facet", "joint"),
                   default="subtract",
                   help="with --catalog/--detect, lensfit's own: 'subtract' (default) "
                        "fits each source with its neighbours' models subtracted "
                        "(Gauss-Seidel), 'joint' fits overlapping groups jointly, 'facet' "
                        "fits each source once on the data as they are")
    m.add_argument("--work", help="with --catalog/--detect: work directory of the run's "
                   "checkpoints; a run started again with the same arguments resumes "
                   "from it (default: OUT.parts, removed once OUT is written)")
    m.add_argument("--keep-work", action="store_true",
                   help="keep the work directory after OUT is written")
    m.add_argument("--chunk", type=int_arg(1), default=None,
                   help="with --catalog/--detect: sources per task of the image methods "
                        "(16)")
    add_execution(m)


def measure_field(a, methods: dict, specs: dict) -> int:
    """Run ``measure`` on a field (``methods``: the built methods, checked; ``specs``:
    their names and options, rebuilt where the measurements run)."""
    import numpy as np

    from ..errors import ConfigError
    from ..io.catalogues import read_source_catalogue, write_shape_catalogue
    from ..io.ms import phase_centre
    from ..pipeline.field_measure import FieldMeasureRun, measure_field_run

    if a.detect and a.catalog is not None:
        raise ConfigError("catalog", a.catalog, "either --catalog or --detect, not both")
    if a.calibration == "self" and "lensfit" not in methods:
        raise ConfigError("calibration", "self", "lensfit among --methods")
    if (a.catalog is None and not a.detect) or a.out is None:
        raise ConfigError("out" if a.out is None else "catalog", None,
                          "--catalog or --detect, and --out, to measure a field")
    extra, meta = {}, {}
    if a.detect:
        cat, extra, meta = _detected(a)
    else:
        cat = read_source_catalogue(a.catalog,
                                    phase_centre=phase_centre(a.ms, field_id=a.field))
    seeds = {k: np.asarray(cat[k], float) for k in ("flux_jy", "scale_arcsec") if k in cat}
    radec = np.stack([cat["ra_rad"], cat["dec_rad"]], axis=1)
    work = a.work or f"{Path(a.out)}.parts"
    run = FieldMeasureRun(ms=str(a.ms), radec=radec, methods=specs,
                          imaging=load_config(a.config).imaging, work=work,
                          separation=a.separation,
                          lensfit_separation=a.lensfit_separation, seeds=seeds,
                          data_column=a.data_column, field_id=a.field, sigma=a.sigma,
                          workers=a.workers, scheduler=a.scheduler,
                          progress=not a.no_progress, chunk=a.chunk)
    keep = a.keep_work or a.calibration == "self"
    results = measure_field_run(run, keep_work=keep)
    if a.calibration == "self":
        _self_calibrate(a, methods["lensfit"], results["lensfit"], extra)
        if not a.keep_work:
            import shutil

            shutil.rmtree(work, ignore_errors=True)
    out = write_shape_catalogue(a.out, ra_rad=cat["ra_rad"], dec_rad=cat["dec_rad"],
                                results=results,
                                meta={"ms": str(a.ms), "sigma": a.sigma,
                                      "seeded": bool(seeds), "separate": a.separation,
                                      "lfsep": a.lensfit_separation,
                                      "calib": a.calibration, **meta},
                                convention=a.convention, extra=extra)
    for name, res in results.items():
        n_bad = sum(1 for r in res if r.flag)
        print(f"measured {len(res)} sources ({n_bad} flagged) of {a.ms} with {name}")
    print(f"wrote {out}")
    return 0


def _self_calibrate(a, lensfit, fits: list, extra: dict) -> None:
    """``--calibration self``: lensfit's fits self-calibrated on the MS's own coverage
    and noise (columns ``r11..r22_lensfit``, ``b1``, ``b2_lensfit``, ``cal_flag_lensfit``
    into ``extra``)."""
    import numpy as np

    from ..calibration.selfcal import self_calibrate_sources
    from ..io.ms import read_ms

    cfg = load_config(a.config)
    ms = read_ms(a.ms, data_column=a.data_column, field_id=a.field, sigma=a.sigma)
    rows = self_calibrate_sources(ms.visibilities, fits, method=lensfit,
                                  image_size=cfg.imaging.image_size,
                                  pixel_scale_arcsec=cfg.imaging.pixel_scale_arcsec)
    for c in ("r11", "r12", "r21", "r22", "b1", "b2", "cal_flag"):
        extra[f"{c}_lensfit"] = np.array([r[c] for r in rows])


def _detected(a) -> tuple[dict, dict, dict]:
    """``measure --detect``: the detected sources (``ra_rad``, ``dec_rad`` and seeds), their
    ``det_*`` columns and header keywords (:func:`radioshear.detection.detect_field_ms`)."""
    import numpy as np

    from ..detection import detect_field_ms, seed_models
    from ..errors import DataError
    from ..imaging.field_image import FieldImagingConfig

    imaging = FieldImagingConfig.for_field(a.field_size, pixel_scale_arcsec=a.pixel_scale,
                                           taper_arcsec=a.taper)
    field, det = detect_field_ms(a.ms, imaging, thresh_pix=a.thresh_pix,
                                 thresh_isl=a.thresh_isl, data_column=a.data_column,
                                 field_id=a.field, sigma=a.sigma, images=a.images,
                                 overwrite=a.overwrite)
    if len(det) == 0:
        raise DataError(f"{a.ms}: PyBDSF detected no source above {a.thresh_pix} rms in the "
                        f"{a.field_size}′ field (noise {field.noise_rms:.3g} Jy/beam)")
    cat = {"ra_rad": np.deg2rad(det["ra_deg"]), "dec_rad": np.deg2rad(det["dec_deg"]),
           **seed_models(det)}
    extra = {f"det_{c}": det[c] for c in det.colnames}
    bmaj, bmin, bpa = field.beam_deg
    meta = {"detect": True, "npix": field.npix, "pixscale": a.pixel_scale,
            "taper": a.taper, "threshpx": a.thresh_pix, "threshis": a.thresh_isl,
            "noiserms": field.noise_rms, "bmaj": bmaj, "bmin": bmin, "bpa": bpa}
    return cat, extra, meta
