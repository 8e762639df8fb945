"""The motion simulator's drives as bags (``terragp motion simulate --bag``): one training
drive per terrain and the test drive, for ``terragp motion train --bag`` and ``predict --bag``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from terragp._rng import RNGLike, as_generator, base_seed
from terragp.config import Config, as_config
from terragp.errors import InputError, OutputExistsError

__all__ = ["simulate_drive_bags"]


def simulate_drive_bags(out_dir: str | Path, random_state: RNGLike = 0, quick: bool = True,
                        flavour: str = "mcap", force: bool = False,
                        config: Config | None = None, n_cases: int | None = None,
                        n_test_positions: int = 190) -> dict:
    """The motion simulator's drives as bags: one training drive per terrain and the test drive.

    The drives are those of ``terragp motion reproduce`` for the same seed
    (:func:`terragp.sim.drives.simulate_training_drives`,
    :func:`~terragp.sim.drives.simulate_test_drive`), written with
    :func:`terragp.io.write_drive_log` (commands, 100 Hz IMU, odometry = the true pose; per-step
    terrain labels on ``/terragp/meta``), stamped from
    :data:`terragp.sim.arena_bag.SIM_EPOCH_NS` (2024-01-01 UTC) as a robot's clock would.

    Parameters
    ----------
    out_dir : str or Path
        Gets ``train_<terrain>`` per terrain and ``test`` (``.bag`` files for ``"ros1"``).
    random_state : int, numpy Generator or None
        The drives' seeds are drawn from it as in ``terragp motion reproduce``
        (:func:`terragp.evaluation.motion_reproduce.reproduce_motion`).
    quick : bool
        300 command steps per training drive (1500, the paper's, otherwise).
    flavour : {"mcap", "sqlite3", "ros1"}
    force : bool
        Replace existing bags of these names.
    config : Config, optional
        Topic names written.
    n_cases : int, optional
        Command steps per training drive (overrides ``quick``).
    n_test_positions : int
        Positions of the test drive (190: 63 s at 3 Hz).

    Returns
    -------
    dict
        ``train`` (terrain -> bag), ``test`` (bag), ``bag_args`` (``BAG:TERRAIN`` strings for
        ``motion train``), ``n_cases``, ``n_test_positions``, ``simulate_s``, ``write_s``.

    Raises
    ------
    OutputExistsError
        A bag of these names exists and ``force`` is false, or ``out_dir`` is a file (checked
        before simulating).
    ValueError
        An unknown ``flavour``.
    InputError
        ``n_cases`` outside [10, 20000] or ``n_test_positions`` outside [9, 20000] (checked
        before anything is written).
    """
    from terragp._outdir import staged_output_dir
    from terragp.io import check_flavour, check_target, write_drive_log
    from terragp.sim.arena_bag import at_epoch
    from terragp.sim.drives import (
        DEFAULT_TERRAINS,
        MAX_STEPS,
        MIN_CASES,
        check_n_positions,
        simulate_test_drive,
        simulate_training_drives,
    )

    cfg = as_config(config)
    out = Path(out_dir)
    suffix = ".bag" if flavour == "ros1" else ""
    names = {t: out / f"train_{t}{suffix}" for t in DEFAULT_TERRAINS}
    test_path = out / f"test{suffix}"
    for p in [*names.values(), test_path]:
        check_flavour(p, flavour)
        check_target(p, force)
    n = (300 if quick else 1500) if n_cases is None else int(n_cases)
    if not MIN_CASES <= n <= MAX_STEPS:
        raise InputError(f"n_cases must be between {MIN_CASES} and {MAX_STEPS} command steps "
                         f"per training drive, got {n_cases}")
    check_n_positions(n_test_positions)
    if os.path.lexists(out) and not out.is_dir():  # refused before simulating, not after
        raise OutputExistsError(f"{out} exists and is not a folder; choose another output folder")
    seeds = as_generator(base_seed(random_state)).integers(2**31, size=8)  # as motion reproduce
    t0 = time.perf_counter()
    train = simulate_training_drives(n, random_state=int(seeds[0]))
    test = simulate_test_drive(int(n_test_positions), tuple(DEFAULT_TERRAINS),
                               random_state=int(seeds[1]))
    t1 = time.perf_counter()
    # every bag is written into a staging folder and the set moved into ``out`` at once: an
    # interrupt or a failure leaves ``out`` as it was (a folder made for it is removed again)
    outputs = [p.name for p in [*names.values(), test_path]]
    with staged_output_dir(out, outputs, force=force, what="drive bags") as stage:
        for t, log in train.items():
            write_drive_log(at_epoch(log), stage / names[t].name, flavour=flavour, config=cfg)
        write_drive_log(at_epoch(test), stage / test_path.name, flavour=flavour, config=cfg)
    written = {t: str(names[t]) for t in train}
    test_written = str(test_path)
    t2 = time.perf_counter()
    return {"train": written, "test": test_written,
            "bag_args": [f"{p}:{t}" for t, p in written.items()], "n_cases": n,
            "n_test_positions": int(n_test_positions), "simulate_s": t1 - t0, "write_s": t2 - t1}
