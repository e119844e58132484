"""How a study's controllers cope with perturbations: every controller evaluated on a grid of perturbation levels
(``env.perturb``), all controllers of a cell side by side in one simulator from the same starts, as the study's
evaluation runs them; resumable; then statistics per level and architecture, figures and a markdown report
(``scripts/robustness.py`` is the command line).

    python scripts/robustness.py study=results/study out=results/robustness_scaled device=cuda
    python scripts/robustness.py report=results/robustness_scaled doc=docs/ROBUSTNESS.md
"""

from __future__ import annotations

import csv
import json
import textwrap
from dataclasses import dataclass
from datetime import date
from pathlib import Path
from typing import Callable

import numpy as np

from hexnewton.cli import parse_options
from hexnewton.errors import ConfigError
from hexnewton.stats import mean_interval, welch_p
from hexnewton.study import profiles
from hexnewton.study.options import ROBUSTNESS_OPTIONS

ARCHS = ("centralized", "decentralized")


@dataclass(frozen=True)
class Perturbation:
    levels: tuple  # the grid's levels, the unperturbed one first where there is one
    unit: str  # what a level is, with its unit
    overrides: Callable[[object], dict]  # the evaluation config's overrides at a level
    description: str
    ground: bool = False  # the levels are evaluation terrains (hexnewton.study.profiles.TERRAIN_KINDS), not values
    unperturbed_first: bool = True  # the first level is the unperturbed evaluation (no leg failed, the friction kept)


PERTURBATIONS: dict[str, Perturbation] = {
    "weakness": Perturbation(
        (1.0, 0.75, 0.5, 0.35),
        "torque factor of every leg",
        lambda scale: {"env.perturb.leg_torque_scale": [float(scale)] * 6},
        "every leg's actuators weakened to a share of their torque (env.perturb.leg_torque_scale)",
    ),
    "failed_leg": Perturbation(
        (0, 1, 2, 3, 4, 5),
        "leg index (hexnewton.robot.LEG_NAMES)",
        lambda leg: {"env.perturb.failed_leg": int(leg)},
        "one leg limp (no torque) from the start of every episode (env.perturb.failed_leg)",
        unperturbed_first=False,
    ),
    "locked_leg": Perturbation(
        (0, 1, 2, 3, 4, 5),
        "leg index (hexnewton.robot.LEG_NAMES)",
        lambda leg: {"env.perturb.failed_leg": int(leg), "env.perturb.failed_leg_mode": "locked"},
        "one leg's joints locked at their starting angles in every episode (env.perturb.failed_leg_mode=locked)",
        unperturbed_first=False,
    ),
    "delay": Perturbation(
        (0, 1, 2),
        "control steps",
        lambda steps: {"env.perturb.action_delay": int(steps)},
        "each action applied this many control steps late (env.perturb.action_delay)",
    ),
    "push": Perturbation(
        (0.0, 0.5, 1.0, 2.0),
        "impulse [N·s], every 2 s",
        lambda impulse: {"env.perturb.push_impulse": float(impulse)},
        "a horizontal push of the body in a random direction every 2 s (env.perturb.push_impulse)",
    ),
    "obs_noise": Perturbation(
        (0.0, 0.01, 0.02, 0.04),
        "std of the segment positions' noise [m]",
        lambda std: {"env.perturb.obs_noise": {"segment_positions": float(std)}},
        "Gaussian noise on the observed segment positions, new every step (env.perturb.obs_noise)",
    ),
    "mass": Perturbation(
        (1.0, 1.5, 2.0, 3.0),
        "factor of the body's mass and inertia",
        lambda scale: {"env.perturb.body_mass_scale": [float(scale)] * 2},
        "a payload: the body (base link) heavier by this factor, legs unchanged (env.perturb.body_mass_scale)",
    ),
    "friction": Perturbation(
        (1.5, 1.0, 0.5, 0.2),
        "friction coefficient of every contact",
        lambda mu: {"env.perturb.friction": [float(mu)] * 2},
        "the friction coefficient of every contact of the robot (env.perturb.friction)",
        unperturbed_first=False,
    ),
    "ground": Perturbation(
        ("flat", "bumpy_2cm", "bumpy_4cm", "steps_4cm", "slope_10deg"),
        "evaluation terrain (tasks/eval_terrains.yaml; slopes and relief in docs/TERRAINS.md)",
        lambda terrain: {},
        "ground uneven at the robot's scale (bumps, steps) and a slope, laid out as the study's own evaluation lays "
        "its maps (tiling, friction, edge)",
        ground=True,
        unperturbed_first=False,  # its first level, flat, is the unperturbed ground only where the grid's is flat
    ),
}
"""The perturbations a grid can hold, by name (in the order of ``PERTURBATION_NAMES``, the command line's)."""


def controller_kind(arch: str, graph: str) -> str:
    """What the grid compares: ``centralized``, ``decentralized`` (the paper's neighbour ring, graph ``local``), or the
    decentralized controller's other neighbour graph by name (``fully_decentral``, ``single_neighbour``,
    ``two_sides``: hexnewton.layout.NEIGHBOUR_GRAPHS)."""
    return arch if arch == "centralized" or graph == "local" else graph


def study_controllers(study: Path, train_terrains: list[str] | None) -> list[dict]:
    """The controllers of ``study`` (its train/<terrain>/<arch>_s<seed>/ folders), each with its newest checkpoint
    and its kind (:func:`controller_kind`, from the checkpoint's neighbour graph)."""
    from hexnewton.evaluation.episodes import config_from_checkpoint
    from hexnewton.rl.checkpoints import checkpoints_in
    from hexnewton.study.protocol import controller_name

    controllers = []
    for run in sorted(p for p in (study / "train").glob("*/*_s*") if p.is_dir()):
        terrain, (arch, seed) = run.parent.name, run.name.rsplit("_s", 1)
        if (train_terrains and terrain not in train_terrains) or arch not in ARCHS:
            continue
        newest = checkpoints_in(run)
        if newest:
            kind = controller_kind(arch, str(config_from_checkpoint(newest[0]).graph))
            controllers.append(
                {
                    "name": controller_name(kind, terrain, int(seed)),
                    "arch": kind,
                    "train_terrain": terrain,
                    "seed": int(seed),
                    "checkpoint": newest[0],
                }
            )
    if not controllers:
        raise ConfigError(f"no trained controllers under {study / 'train'} (run scripts/study.py first)")
    return controllers


def grid_controllers(studies: list[Path], train_terrains: list[str] | None) -> tuple[list[dict], str, list]:
    """The controllers of every study, and the profile and swapped factors they share (their evaluation's); studies
    of other profiles, or two controllers of one kind, training terrain and seed, are refused."""
    controllers, evaluation = [], None
    for study in studies:
        meta_path = study / "study.json"
        if not meta_path.is_file():
            raise ConfigError(f"'{study}' is not a study directory: it has no study.json (scripts/study.py writes one)")
        settings = json.loads(meta_path.read_text()).get("settings") or {}
        this = (settings.get("profile", "scaled"), list(settings.get("swap", [])))
        if evaluation is not None and this != evaluation:
            raise ConfigError(
                f"the studies of one grid share their profile and swapped factors: '{studies[0]}' has {evaluation}, "
                f"'{study}' {this}"
            )
        evaluation = this
        controllers += study_controllers(study, train_terrains)
    names = [c["name"] for c in controllers]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"controllers {twice} are in more than one of the studies {[str(s) for s in studies]}")
    return controllers, *evaluation


def fall_measure(profile: str, swap: list[str]) -> str:
    """The grid's fall (a key of profiles.FALL_MEASURES): ``flips`` where the variant's body may touch the ground in
    its gait (hexnewton.study.profiles.body_contact_is_a_fall), else ``falls``."""
    return "falls" if profiles.body_contact_is_a_fall(profile, swap) else "flips"


def cell_result(path: Path, measure: str) -> dict | None:
    """A cell's episodes as read_eval_csv reads them, or None where it must be evaluated: missing, corrupt, or
    written before flips were recorded where the grid counts them."""
    from hexnewton.study.protocol import read_eval_csv

    cell = read_eval_csv(path)
    if cell is not None and measure == "flips" and cell["rows"] and cell["rows"][0].get("flipped") in (None, ""):
        print(f"  {path} records no flips (written before they were); evaluating again", flush=True)
        return None
    return cell


def cell_path(out: Path, perturbation: str, level, controller: dict, terrain: str) -> Path:
    return out / "eval" / f"{perturbation}_{level}" / f"{controller['name']}_on_{terrain}.csv"


def card_name(device: str) -> str:
    """The GPU's name for a cuda device, else ``cpu``."""
    if device.startswith("cuda"):
        import torch

        return torch.cuda.get_device_name(torch.device(device))
    return "cpu"


def level_packs(levels: list, controllers: int, episodes: int, limit: int) -> list[list]:
    """The levels in consecutive packs that each fill one simulator of at most ``limit`` envs (``controllers`` x
    ``episodes`` envs per level; a level that alone needs more is a pack of its own)."""
    per_level = max(1, limit // max(1, controllers * episodes))
    return [levels[i : i + per_level] for i in range(0, len(levels), per_level)]


def simulator_limit(args: dict, ground: dict) -> int:
    """The most envs of one simulator of the grid: ``envs_per_simulator``, on a height field at most as many as Newton
    sorts the contacts of (so that a controller's episodes do not depend on what shares its simulator)."""
    from hexnewton.sim.scene import SORTED_CONTACTS_MAX_ENVS
    from hexnewton.sim.terrains import make_terrain

    terrain = ground["env.terrain"]
    plane = make_terrain(terrain["name"], terrain.get("params") or {}, seed=terrain.get("seed", 0)).is_plane
    return args["envs_per_simulator"] if plane else min(args["envs_per_simulator"], SORTED_CONTACTS_MAX_ENVS)


CELL_SETTINGS = ("profile", "swap", "study", "eval_terrain", "episodes", "steps")
"""What a grid's result files depend on beside the controller and the level: a grid resumes only with these as it was
started (the device, the perturbations asked for and how many envs share a simulator may change)."""


def write_grid_record(out: Path, meta: dict) -> None:
    (out / "robustness.json").write_text(json.dumps(meta, indent=1, default=str))


def grid_record(out: Path, meta: dict) -> dict:
    """The record ``robustness.json`` of the grid in ``out`` for this call's settings ``meta``, written: a new grid's,
    or the existing one's with this call's options, refused if a setting of CELL_SETTINGS differs from the grid's.
    ``evaluations`` lists the cards (and dates) that evaluated cells; a call that evaluates nothing adds none;
    ``perturbations`` those that the grid's calls asked for, this one's and the earlier ones'."""
    from hexnewton.study.protocol import refuse_other_settings

    path = out / "robustness.json"
    old = json.loads(path.read_text()) if path.is_file() else {}
    if old:
        as_written = lambda value: json.loads(json.dumps(value, default=str))  # noqa: E731  (lists, None, paths)
        differ = [key for key in CELL_SETTINGS if as_written(old.get(key)) != as_written(meta.get(key))]
        refuse_other_settings(out, "robustness grid", differ, old, meta)
    asked = set(old.get("perturbations", [])) | set(meta["perturbations"])
    meta = {**meta, "evaluations": recorded_evaluations(old), "perturbations": [n for n in PERTURBATIONS if n in asked]}
    write_grid_record(out, meta)
    return meta


def recorded_evaluations(meta: dict) -> list[dict]:
    """The cards and dates a grid's record says evaluated its cells (a record written before it listed them: its one
    card and date)."""
    return meta.get("evaluations") or ([{"card": meta["card"], "date": meta["date"]}] if "card" in meta else [])


def evaluated_on(meta: dict) -> str:
    """The cards and dates that evaluated a grid's cells, for its report."""
    evaluations = recorded_evaluations(meta)
    if not evaluations:
        return "an unrecorded device"
    return ", ".join(f"{e['card']} ({e['date']})" for e in evaluations)


def run_grid(args: dict) -> Path:
    """Evaluate every controller of ``args['study']`` at every level of the perturbations asked for, skipping the
    cells whose result files are there; write the summary. The levels of a perturbation share a simulator, side by
    side (each controller's group of envs at each level its own perturbation), up to ``envs_per_simulator`` envs; the
    ground's levels are terrains, one simulator each. The summary's path."""
    from hexnewton.evaluation.episodes import evaluate_side_by_side, summarize_rows, write_episode_csv

    studies, out = [Path(s) for s in args["study"].split(",")], Path(args["out"])
    controllers, profile, swap = grid_controllers(studies, args["train_terrains"])
    how = profiles.evaluation_settings(profile, swap)
    measure = fall_measure(profile, swap)
    out.mkdir(parents=True, exist_ok=True)
    meta = grid_record(out, {"profile": profile, "swap": swap, **args})
    this_call = {"card": card_name(args["device"]), "date": str(date.today())}
    rows, episodes = [], args["episodes"]
    for name in args["perturbations"]:
        perturbation = PERTURBATIONS[name]
        terrain_of = {level: level if perturbation.ground else args["eval_terrain"] for level in perturbation.levels}
        paths = {
            (level, c["name"]): cell_path(out, name, level, c, terrain_of[level])
            for level in perturbation.levels
            for c in controllers
        }
        cells = {key: cell_result(path, measure) for key, path in paths.items()}
        todo = {lv: [c for c in controllers if cells[(lv, c["name"])] is None] for lv in perturbation.levels}
        levels = [lv for lv in perturbation.levels if todo[lv]]
        if perturbation.ground:
            packs = [[level] for level in levels]
        else:
            ground = profiles.evaluation_terrain(profile, args["eval_terrain"], swap)
            packs = level_packs(levels, len(controllers), episodes, simulator_limit(args, ground))
        for pack in packs:
            terrain = terrain_of[pack[0]]
            groups = [(level, c) for level in pack for c in todo[level]]
            print(
                f"[{name} = {', '.join(str(lv) for lv in pack)}] {len(groups)} (level, controller) pairs x "
                f"{episodes} episodes on {terrain} ({len(groups) * episodes} envs in one simulator)",
                flush=True,
            )
            parts = evaluate_side_by_side(
                [c["checkpoint"] for _, c in groups],
                terrain,
                episodes,
                args["device"],
                how.evaluation_joint_noise,
                max_steps=args["steps"],
                stochastic=how.stochastic_evaluation,
                overrides=profiles.evaluation_terrain(profile, terrain, swap),
                group_overrides=[perturbation.overrides(level) for level, _ in groups],
            )
            if this_call not in meta["evaluations"]:  # the grid's record names every card that evaluated cells
                meta["evaluations"].append(this_call)
                write_grid_record(out, meta)
            for (level, c), part in zip(groups, parts):
                path = paths[(level, c["name"])]
                path.parent.mkdir(parents=True, exist_ok=True)
                write_episode_csv(path, part)
                cells[(level, c["name"])] = cell_result(path, measure)  # the summary is of the files, as written
        for level in perturbation.levels:
            for c in controllers:
                s = summarize_rows(cells[(level, c["name"])]["rows"])
                rows.append(
                    {
                        "perturbation": name,
                        "level": level,
                        "controller": c["name"],
                        "arch": c["arch"],
                        "train_terrain": c["train_terrain"],
                        "seed": c["seed"],
                        "eval_terrain": terrain_of[level],
                        **s,
                    }
                )
    path = out / "summary.csv"
    columns, rows = list(rows[0]), summary_with_other_perturbations(path, rows, args["perturbations"])
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    print(f"robustness grid: {len(rows)} cells -> {path}")
    return path


def summary_with_other_perturbations(path: Path, rows: list[dict], asked: list[str]) -> list[dict]:
    """``rows`` (this call's cells, of the perturbations ``asked``) with the rows that the grid's summary at ``path``
    already holds of the other perturbations, in the order of PERTURBATIONS: a call that asks for some perturbations
    adds to the grid's summary and loses none of it (its record's settings are the grid's: ``grid_record``)."""
    from hexnewton.study.report import read_csv

    kept = [r for r in read_csv(path) if r["perturbation"] not in asked] if path.is_file() else []
    order = {name: i for i, name in enumerate(PERTURBATIONS)}
    return sorted(kept + rows, key=lambda r: order[r["perturbation"]])  # stable: each perturbation's rows in order


def is_unperturbed(perturbation: str, level) -> bool:
    """Whether ``level`` of ``perturbation`` is the unperturbed evaluation (its first level, where it has one:
    ``Perturbation.unperturbed_first``)."""
    known = PERTURBATIONS[perturbation]
    return known.unperturbed_first and str(level) == str(known.levels[0])


_FIRST_UNPERTURBED = [name for name, p in PERTURBATIONS.items() if p.unperturbed_first]
UNPERTURBED_CELLS = f"the first level of {', '.join(_FIRST_UNPERTURBED[:-1])} and {_FIRST_UNPERTURBED[-1]}"
"""The grid's unperturbed cells, as the report names them."""


def unperturbed_scores(summary: list[dict]) -> dict[tuple, float]:
    """Each controller's unperturbed score, by (training terrain, controller): its mean return over the grid's
    unperturbed cells (:func:`is_unperturbed`), all from the same starts."""
    cells: dict[tuple, list[float]] = {}
    for r in summary:
        if r.get("controller") and is_unperturbed(r["perturbation"], r["level"]):
            cells.setdefault((r["train_terrain"], r["controller"]), []).append(float(r["mean_return"]))
    return {key: float(np.mean(scores)) for key, scores in cells.items()}


def kept_share(r: dict, unperturbed: dict[tuple, float]) -> float:
    """The share of its unperturbed score that a controller keeps in the summary row ``r`` (not a number where the
    grid holds no unperturbed cell of it, or its unperturbed score is not positive)."""
    base = unperturbed.get((r["train_terrain"], r.get("controller")), float("nan"))
    return float(r["mean_return"]) / base if base > 0 else float("nan")


def level_table(summary: list[dict], measure: str = "falls") -> list[dict]:
    """Per (perturbation, training terrain, level, controller kind): controllers, mean score and its 95 % interval,
    the share of episodes that fell (``measure``: a key of profiles.FALL_MEASURES), and the two-tailed Welch p against
    the centralized controllers at that level, of the scores and of the controllers' shares of falls (theirs: the
    decentralized controllers' against them, the paper's comparison); for another neighbour graph's controllers also
    those against the paper's ring (``ring_welch_p``, ``ring_falls_welch_p``; not a number for the two
    architectures). ``kept``: the mean over controllers of the share of its unperturbed score each keeps
    (:func:`kept_share`), with its 95 % interval and Welch p (``kept_welch_p``, ``ring_kept_welch_p``; not a number at
    the unperturbed level itself): what a perturbation costs each kind, apart from how well it walks unperturbed."""

    def fell(r: dict) -> int:
        # a state the simulator's guard caught (not finite, or unphysically fast) counts as a fall
        return int(r[measure]) + int(r.get("guarded_resets") or 0)

    groups: dict[tuple, dict[str, list[dict]]] = {}
    for r in summary:
        groups.setdefault((r["perturbation"], r["train_terrain"], r["level"]), {}).setdefault(r["arch"], []).append(r)
    unperturbed = unperturbed_scores(summary)
    table = []
    for (name, terrain, level), by_arch in groups.items():
        scores = {a: np.array([float(r["mean_return"]) for r in rs]) for a, rs in by_arch.items()}
        falls = {a: np.array([fell(r) / int(r["episodes"]) for r in rs]) for a, rs in by_arch.items()}
        kept = {a: np.array([kept_share(r, unperturbed) for r in rs]) for a, rs in by_arch.items()}
        kept = {a: shares[np.isfinite(shares)] for a, shares in kept.items()}
        # at the unperturbed level every controller keeps all of its own unperturbed score: nothing to test
        kept_tested = {} if is_unperturbed(name, level) else kept
        empty = np.array([])

        def versus(values: dict, arch: str, reference: str) -> float:
            return welch_p(values.get(arch, empty), values.get(reference, empty))

        for arch, rs in sorted(by_arch.items()):
            other = "decentralized" if arch == "centralized" else arch
            graph = arch not in ARCHS
            ring = {
                f"ring_{key}": versus(values, arch, "decentralized") if graph else float("nan")
                for key, values in (("welch_p", scores), ("falls_welch_p", falls), ("kept_welch_p", kept_tested))
            }
            mean, low, high = mean_interval(scores[arch])
            kept_mean, kept_low, kept_high = mean_interval(kept[arch]) if len(kept[arch]) else (float("nan"),) * 3
            episodes = sum(int(r["episodes"]) for r in rs)
            falls_total = sum(fell(r) for r in rs)
            table.append(
                {
                    "perturbation": name,
                    "train_terrain": terrain,
                    "level": level,
                    "arch": arch,
                    "controllers": len(rs),
                    "mean": mean,
                    "low": low,
                    "high": high,
                    "fall_share": falls_total / episodes if episodes else float("nan"),
                    "kept": kept_mean,
                    "kept_low": kept_low,
                    "kept_high": kept_high,
                    "welch_p": versus(scores, other, "centralized"),
                    "falls_welch_p": versus(falls, other, "centralized"),
                    "kept_welch_p": versus(kept_tested, other, "centralized"),
                    **ring,
                }
            )
    return table


def findings(table: list[dict], alpha: float = 0.05, reference: str = "centralized") -> list[str]:
    """Where each kind of controller differs from the ``reference`` kind, in score, in falls and in the share of its
    unperturbed score kept, as markdown lines: the levels whose Welch p is below ``alpha`` after the
    Benjamini-Hochberg correction over all of that kind's levels (``scipy.stats.false_discovery_control``), by
    perturbation, with the direction; and how many tests there were. ``reference``: ``centralized`` (every other kind
    against it) or ``decentralized`` (the other neighbour graphs against the paper's ring)."""
    from scipy.stats import false_discovery_control

    def cell(r: dict) -> tuple:
        return r["perturbation"], r["train_terrain"], str(r["level"])

    # per measure: its label, the level table's value and p keys, how a value is said (a word and a format), the
    # words for better and worse, and whether more is better
    measures = (
        ("score", "mean", "welch_p", "score", "{:.1f}", "higher", "lower", True),
        ("falls", "fall_share", "falls_welch_p", "falls", "{:.0%}", "fewer", "more", False),
        ("share of the unperturbed score kept", "kept", "kept_welch_p", "keeps", "{:.0%}", "more", "less", True),
    )
    name, prefix = {"centralized": ("centralized", ""), "decentralized": ("the ring", "ring_")}[reference]
    kinds = [k for k in kinds_in(table) if k != reference and (reference == "centralized" or k not in ARCHS)]
    by_cell = {cell(r): r for r in table if r["arch"] == reference}
    lines = []
    for kind in kinds:
        pairs = [(r, by_cell[cell(r)]) for r in table if r["arch"] == kind and cell(r) in by_cell]
        for label, value, p_key, word, number, better, worse, more_is_better in measures:
            key = prefix + p_key

            def leads(r: dict, c: dict) -> bool:  # whether kind row r does better than the reference row c
                return r[value] > c[value] if more_is_better else r[value] < c[value]

            tested = [(r, c) for r, c in pairs if np.isfinite(float(r[key]))]
            if not tested:
                lines.append(
                    f"- **{kind} vs {name}, {label}**: not tested (a Welch test needs two controllers of each kind "
                    "at a level, with values that vary"
                    + ("; and the grid's unperturbed cells of each controller" if value == "kept" else "")
                    + ")"
                )
                continue
            adjusted = false_discovery_control([float(r[key]) for r, _ in tested])
            found = [(r, c, q) for (r, c), q in zip(tested, adjusted) if q < alpha]
            raw = [(r, c) for r, c in tested if float(r[key]) < alpha]
            ahead = sum(leads(r, c) for r, c in raw)
            lines.append(
                f"- **{kind} vs {name}, {label}**: {len(found)} of {len(tested)} levels differ at a "
                f"false-discovery rate of {alpha:.0%} (Benjamini-Hochberg over the {len(tested)}; uncorrected p < "
                f"{alpha:g} at {len(raw)}, about {alpha * len(tested):.0f} expected by chance: {kind} {better} at "
                f"{ahead}, {worse} at {len(raw) - ahead})"
                + (":" if found else "; at no level is the difference beyond what chance gives.")
            )
            for r, c, q in found:
                what = f"{word} {number.format(r[value])} vs {number.format(c[value])}"
                lines.append(
                    f"  - {r['perturbation']} = {level_label(r['perturbation'], r['level'])}, trained on "
                    f"{r['train_terrain']}: {kind} {better if leads(r, c) else worse} ({what}, adjusted p "
                    f"{q:.2g})"
                )
    return lines


def level_label(perturbation: str, level) -> str:
    """A level as the report shows it: a failed or locked leg by its name, anything else as it is."""
    from hexnewton.robot import LEG_NAMES

    return LEG_NAMES[int(level)] if perturbation in CATEGORICAL_LEGS else str(level)


CATEGORICAL_LEGS = ("failed_leg", "locked_leg")
"""Perturbations whose levels are legs: the report names the leg that matters most, not a half-fall level."""


def half_fall_level(rows: list[dict], levels: tuple) -> float | None:
    """The level at which half the episodes fall, linearly between the grid's levels that ``rows`` hold (None if
    never reached)."""
    shares = [
        (float(lv), next((r["fall_share"] for r in rows if float(r["level"]) == float(lv)), None)) for lv in levels
    ]
    known = [(lv, share) for lv, share in shares if share is not None]
    for i, (level, share) in enumerate(known):
        if share >= 0.5:
            if i == 0:
                return level
            before_level, before = known[i - 1]
            return before_level + (0.5 - before) / (share - before) * (level - before_level)
    return None


def half_fall_sentence(rows: list[dict], perturbation) -> str:
    """Where half the episodes of one kind's ``rows`` fall, said so that a grid whose first level already sees half
    of them fall (a profile whose gait lets the body touch the ground) is not read as a threshold."""
    half = half_fall_level(rows, perturbation.levels)
    if half is None:
        return "half the episodes fall at no level of the grid."
    first = next((r for lv in perturbation.levels for r in rows if float(r["level"]) == float(lv)), None)
    if first is not None and first["fall_share"] >= 0.5:
        return (
            f"half the episodes fall already at the grid's first level, {first['level']} ({first['fall_share']:.0%} "
            "of them), so the falls do not tell this perturbation's levels apart."
        )
    return f"half the episodes fall at {half:.3g} ({perturbation.unit})."


def kinds_in(table: list[dict]) -> list[str]:
    """The controller kinds of a level table: the two architectures first, then the other neighbour graphs."""
    present = {r["arch"] for r in table}
    return [a for a in ARCHS if a in present] + sorted(present - set(ARCHS))


def plot_levels(table: list[dict], out: Path, measure: str = "falls") -> None:
    """A column per perturbation and, per training terrain, three rows: the mean score ± 95 % interval, the share of
    episodes that fell (``measure``: a key of profiles.FALL_MEASURES) and the share of its unperturbed score kept ±
    95 % interval, against level, a line per kind of controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["perturbation"] for r in table))
    terrains = sorted({r["train_terrain"] for r in table})
    fig, axes = plt.subplots(
        3 * len(terrains), len(names), figsize=(3.3 * len(names), 7.8 * len(terrains)), dpi=110, squeeze=False
    )
    for column, name in enumerate(names):
        grid = [str(level) for level in PERTURBATIONS[name].levels]
        for row, terrain in enumerate(terrains):
            score_ax, fall_ax, kept_ax = (axes[3 * row + i][column] for i in range(3))
            for arch in kinds_in(table):
                rows = [r for r in table if (r["perturbation"], r["train_terrain"], r["arch"]) == (name, terrain, arch)]
                if not rows:
                    continue
                rows.sort(key=lambda r: grid.index(str(r["level"])))
                x = np.arange(len(rows))
                score_ax.plot(x, [r["mean"] for r in rows], marker="o", label=arch)
                score_ax.fill_between(x, [r["low"] for r in rows], [r["high"] for r in rows], alpha=0.25)
                fall_ax.plot(x, [100 * r["fall_share"] for r in rows], marker="o", label=arch)
                kept_ax.plot(x, [100 * r["kept"] for r in rows], marker="o", label=arch)
                kept_ax.fill_between(
                    x, [100 * r["kept_low"] for r in rows], [100 * r["kept_high"] for r in rows], alpha=0.25
                )
                for ax in (score_ax, fall_ax, kept_ax):  # the ground's levels are terrain names: slanted
                    slant = {"rotation": 25, "ha": "right"} if PERTURBATIONS[name].ground else {}
                    ax.set_xticks(x, [level_label(name, r["level"]) for r in rows], fontsize=7, **slant)
            score_ax.set_title(f"{name}, trained on {terrain}", fontsize=9)
            kept_ax.set_xlabel(textwrap.fill(PERTURBATIONS[name].unit, 48), fontsize=7)  # within its panel
            fall_ax.set_ylim(-3, 103)
            for ax in (score_ax, fall_ax, kept_ax):
                ax.grid(alpha=0.3)
            if column == 0:
                score_ax.set_ylabel("score (mean return)", fontsize=8)
                fall_ax.set_ylabel(f"episodes that {'flipped' if measure == 'flips' else 'fell'} [%]", fontsize=8)
                kept_ax.set_ylabel("unperturbed score kept [%]", fontsize=8)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def report(outs: list[Path], doc: Path) -> None:
    """levels.csv and robustness.png in each grid directory of ``outs`` (from its summary.csv), and the markdown
    report ``doc``: one part per grid, under a heading of its own where there are several."""
    import os

    many = len(outs) > 1
    lines = [
        "# Robustness of the study's controllers",
        "",
        f"*Generated by `scripts/robustness.py report={','.join(str(out) for out in outs)}"
        + (f" doc={Path(os.path.relpath(doc))}" if many else "")
        + "` from the result files there; edit the generator, not this file.*",
        "",
    ]
    for out in outs:
        lines += grid_report(out, doc, "###" if many else "##")
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines))
    print(f"robustness report: {doc}")


def friction_note(name: str, meta: dict, levels: list[str]) -> list[str]:
    """The report's note on the ground's friction where a perturbation changes it: the friction levels replace the
    evaluation ground's own coefficient, and each ground of the ground perturbation has the friction its kind of
    training ground has in the grid's profile (the paper profile: 10 on flat, 1 on uneven ground)."""
    perturbation = PERTURBATIONS[name]
    if name != "friction" and not perturbation.ground:
        return []
    swap = list(meta.get("swap") or [])

    def friction(terrain: str) -> float:
        return profiles.evaluation_terrain(meta["profile"], terrain, swap)["env.terrain"]["friction"]

    own = friction(meta["eval_terrain"])
    if name == "friction":
        return [
            f"Each level replaces the friction of the evaluation ground ({meta['eval_terrain']}, {own:g} in the "
            f"{meta['profile']} profile): a level below {own:g} lowers it, and a share kept above 100 % means faster "
            "with less friction.",
            "",
        ]
    grounds = {level: friction(level) for level in dict.fromkeys(levels)}
    note = "Friction of each ground (that of its kind of training ground in this profile): " + ", ".join(
        f"{level} {mu:g}" for level, mu in grounds.items()
    )
    if any(mu != own for mu in grounds.values()):
        note += (
            ". Where it differs from the evaluation ground's, a level's score and share kept mix its relief with its "
            "friction; the friction perturbation's level of the same coefficient, on even ground, separates the two"
        )
    return [note + ".", ""]


def grid_report(out: Path, doc: Path, heading: str) -> list[str]:
    """One grid's part of the report (its sections at markdown level ``heading``, its title one level up where the
    report holds several), with its levels.csv and robustness.png written into ``out``."""
    import os

    from hexnewton.study.report import read_csv

    meta_path = out / "robustness.json"
    if not meta_path.is_file():
        raise ConfigError(f"'{out}' holds no robustness grid: it has no robustness.json (scripts/robustness.py)")
    meta = json.loads(meta_path.read_text())
    summary = read_csv(out / "summary.csv")
    measure = fall_measure(meta["profile"], list(meta.get("swap") or []))
    table = level_table(summary, measure)
    with open(out / "levels.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    plot_levels(table, out / "robustness.png", measure)
    print(f"robustness grid: {out / 'levels.csv'}, {out / 'robustness.png'}")
    rel = Path(os.path.relpath(out, doc.parent))
    studies = ", ".join(f"`{study}`" for study in str(meta["study"]).split(","))
    graphs = [kind for kind in kinds_in(table) if kind not in ARCHS]
    controllers = len({(r["train_terrain"], r["controller"]) for r in summary})
    title = f"{heading[1:]} The grid `{out}`: {controllers} controllers ({', '.join(kinds_in(table))})"
    lines = [title, ""] if heading != "##" else []
    lines += [
        f"Controllers of {studies} ({meta['profile']} profile), evaluated on {evaluated_on(meta)}, "
        f"{meta['episodes']} episodes each per level on "
        f"{meta['eval_terrain']} (the ground perturbation: on its own terrains), all controllers of a level side by "
        "side from the same starts, evaluated as their study evaluates. Score: a controller's mean return; mean over "
        "controllers with its 95 % t-interval; falls: the share of episodes in which "
        f"{profiles.FALL_MEASURES[measure]}, whether or not that ended the episode, or that ended in a guarded reset "
        "(a state not finite or unphysically fast)"
        + (
            ""
            if measure == "falls"
            else " (this profile's episodes go on with the body on the ground, and its gaits let the body touch it "
            "unperturbed, so a touch is no fall here)"
        )
        + "; kept: the share of its own unperturbed score (its mean over the grid's unperturbed cells, "
        f"{UNPERTURBED_CELLS}) that a controller keeps at the level, mean over "
        "controllers with its 95 % t-interval: what the perturbation costs, apart from how well each kind walks "
        "unperturbed; Welch p: each kind of controller against the "
        "centralized ones at that level (the centralized row: the decentralized against them). Kinds: centralized, "
        "decentralized (the paper's neighbour ring) and, where a study trained them, the decentralized controllers "
        "of other neighbour graphs by name (hexnewton.layout.NEIGHBOUR_GRAPHS)"
        + ("; Welch p vs the ring: such a graph's controllers against the ring's." if graphs else "."),
        "",
    ]
    missing = [name for name in PERTURBATIONS if name not in {r["perturbation"] for r in table}]
    if missing:
        lines += [
            f"Not evaluated yet: {', '.join(missing)} (`scripts/robustness.py` resumes the grid with the cells that "
            "are there).",
            "",
        ]
    lines += [f"{heading} Where decentralization helps, hurts or makes no difference", ""]
    lines += findings(table)
    if graphs:
        lines += ["", "Against the paper's neighbour ring:", ""] + findings(table, reference="decentralized")
    lines += [
        "",
        "A level's Welch p compares the controllers' mean scores (or their shares of episodes that fell, or of "
        "their unperturbed scores kept) between the two kinds at that level; the many levels are many tests, so the "
        "list above keeps those that survive the "
        "Benjamini-Hochberg correction over all levels of the kind. The tables below give every level.",
        "",
    ]
    for name in dict.fromkeys(r["perturbation"] for r in table):
        perturbation = PERTURBATIONS[name]
        lines += [f"{heading} {name}: {perturbation.description}", "", f"Level: {perturbation.unit}.", ""]
        mine = [r for r in table if r["perturbation"] == name]
        lines += friction_note(name, meta, [r["level"] for r in mine])
        ring = " Welch p vs the ring | falls' Welch p vs the ring | kept's Welch p vs the ring |" if graphs else ""
        lines += [
            "| trained on | level | kind | controllers | score (95 % interval) | falls | kept (95 % interval) "
            "| Welch p | falls' Welch p | kept's Welch p |" + ring,
            "|---|---|---|---|---|---|---|---|---|---|" + ("---|---|---|" if graphs else ""),
        ]
        for r in mine:
            lines.append(
                f"| {r['train_terrain']} | {level_label(name, r['level'])} | {r['arch']} | {r['controllers']} "
                f"| {r['mean']:.1f} ({r['low']:.1f} to {r['high']:.1f}) | {r['fall_share']:.0%} "
                f"| {share_interval(r)} | {r['welch_p']:.3g} | {r['falls_welch_p']:.3g} | {r['kept_welch_p']:.3g} |"
                + (
                    f" {r['ring_welch_p']:.3g} | {r['ring_falls_welch_p']:.3g} | {r['ring_kept_welch_p']:.3g} |"
                    if graphs
                    else ""
                )
            )
        lines.append("")
        for terrain in sorted({r["train_terrain"] for r in mine}):
            for arch in kinds_in(mine):
                rows = [r for r in mine if (r["train_terrain"], r["arch"]) == (terrain, arch)]
                if not rows:
                    continue
                if name in CATEGORICAL_LEGS or perturbation.ground:
                    worst = min(rows, key=lambda r: r["mean"])
                    what = "ground" if perturbation.ground else "leg"
                    lines.append(
                        f"- {arch}, trained on {terrain}: the {what} that costs most is "
                        f"{level_label(name, worst['level'])} (score {worst['mean']:.1f})."
                    )
                else:
                    lines.append(f"- {arch}, trained on {terrain}: {half_fall_sentence(rows, perturbation)}")
        lines.append("")
    lines += [f"{heading} Figure", "", f"![robustness]({rel / 'robustness.png'})", ""]
    return lines


def share_interval(r: dict) -> str:
    """A level table row's kept share with its interval, in per cent (a dash where the grid cannot tell it)."""
    if not np.isfinite(r["kept"]):
        return "-"
    return f"{r['kept']:.0%} ({r['kept_low']:.0%} to {r['kept_high']:.0%})"


def grid_args(argv: list[str]) -> dict:
    """The command line's options for :func:`run_grid`: lists split, the device and the output directory resolved."""
    args, _ = parse_options(argv, ROBUSTNESS_OPTIONS)
    if not args["study"]:
        raise ConfigError("study=<study directory> (or report=<robustness directory>) is required")
    # beside the study would write into a committed results/ directory: logs/ instead
    args["out"] = args["out"] or str(Path("logs") / "robustness" / Path(args["study"].split(",")[0]).resolve().name)
    args["perturbations"] = args["perturbations"].split(",")
    args["train_terrains"] = args["train_terrains"].split(",") if args["train_terrains"] else None
    if args["device"] == "auto":
        import torch

        args["device"] = "cuda" if torch.cuda.is_available() else "cpu"
    return args


def main(argv: list[str]) -> int:
    args, _ = parse_options(argv, ROBUSTNESS_OPTIONS)
    if args["report"]:
        outs = [Path(out) for out in args["report"].split(",")]
        report(outs, Path(args["doc"] or outs[0] / "REPORT.md"))
        return 0
    run_grid(grid_args(argv))
    return 0
