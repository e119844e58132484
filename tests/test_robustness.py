"""The robustness grid: a study's controllers under perturbation levels, resumable, and its report."""

import csv
import importlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hexnewton.errors import ConfigError

STUDY = Path(__file__).resolve().parents[1] / "results/study"


def _small_study(root: Path) -> Path:
    """Two controllers of the committed scaled study (one per architecture), as a study directory of their own."""
    study = root / "study"
    (study / "train" / "flat").mkdir(parents=True)
    shutil.copy(STUDY / "study.json", study / "study.json")
    for name in ("centralized_s0", "decentralized_s0", "decentralized_s1"):
        shutil.copytree(STUDY / "train" / "flat" / name, study / "train" / "flat" / name)
    return study


def test_a_grid_evaluates_every_level_resumes_and_its_report_compares_the_architectures(tmp_path, capsys):
    robustness = importlib.import_module("hexnewton.study.robustness")
    study, out = _small_study(tmp_path), tmp_path / "grid"
    args = [f"study={study}", f"out={out}", "perturbations=delay,failed_leg", "episodes=3", "steps=30", "device=cpu"]
    assert robustness.main(args) == 0
    with open(out / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 * (3 + 6), "three controllers at every level of both perturbations"
    # a perturbation's levels share one simulator; the unperturbed level is the study's own evaluation of the same
    # controllers from the same starts, and a perturbed one what it is in a simulator of its own
    from hexnewton.evaluation.episodes import evaluate_side_by_side

    assert "[delay = 0, 1, 2] 9 (level, controller) pairs x 3 episodes on flat (27 envs" in capsys.readouterr().out
    checkpoints = [next((study / "train/flat" / n).glob("model_*.pt")) for n in ("centralized_s0", "decentralized_s0")]
    for level, extra in (("delay_0", {}), ("failed_leg_2", {"env.perturb.failed_leg": 2})):
        alone = evaluate_side_by_side(checkpoints, "flat", 3, "cpu", 0.05, max_steps=30, overrides=extra)
        for name, result in zip(("centralized_flat_s0", "decentralized_flat_s0"), alone):
            with open(out / "eval" / level / f"{name}_on_flat.csv") as f:
                returns = [float(r["return"]) for r in csv.DictReader(f)]
            np.testing.assert_allclose(returns, result["return"], rtol=1e-5, err_msg=level)

    # a delay of two control steps changes what the controllers do
    def scores(level: tuple[str, str]) -> dict[str, float]:
        return {r["controller"]: float(r["mean_return"]) for r in rows if (r["perturbation"], r["level"]) == level}

    delayed, undelayed = scores(("delay", "2")), scores(("delay", "0"))
    assert all(abs(delayed[c] - undelayed[c]) > 1e-3 for c in delayed)
    capsys.readouterr()
    # the record names the card that evaluated the cells; as if a GPU had evaluated them:
    record = json.loads((out / "robustness.json").read_text())
    assert [e["card"] for e in record["evaluations"]] == ["cpu"]
    record["evaluations"] = [{"card": "NVIDIA H200", "date": "2026-12-23"}]
    (out / "robustness.json").write_text(json.dumps(record))
    # resumed: every cell is there, nothing is evaluated again, and a call that evaluates nothing adds no card
    before = {p: p.stat().st_mtime_ns for p in (out / "eval").rglob("*.csv")}
    assert robustness.main(args) == 0
    assert "pairs x" not in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in (out / "eval").rglob("*.csv")} == before
    assert json.loads((out / "robustness.json").read_text())["evaluations"] == record["evaluations"]
    # resumed with other episodes: refused before anything is evaluated, naming both
    with pytest.raises(ConfigError, match=r"made with episodes=3; this call asks for episodes=4: give it another out="):
        robustness.main([a if a != "episodes=3" else "episodes=4" for a in args] + ["perturbations=push"])
    assert {p: p.stat().st_mtime_ns for p in (out / "eval").rglob("*.csv")} == before
    # a call that asks for another perturbation adds it to the summary and keeps the rows the summary holds, even where
    # their cells' files are gone (the summary and record carried to another machine), in the perturbations' order
    carried = tmp_path / "carried"
    carried.mkdir()
    for name in ("summary.csv", "robustness.json"):
        shutil.copy(out / name, carried / name)
    other = [a for a in args if not a.startswith(("out=", "perturbations="))]
    assert robustness.main(other + [f"out={carried}", "perturbations=push"]) == 0
    with open(carried / "summary.csv") as f:
        grown = list(csv.DictReader(f))
    names = [r["perturbation"] for r in grown]
    assert names == sorted(names, key=list(robustness.PERTURBATIONS).index) and "push" in names
    with open(out / "summary.csv") as f:
        assert [r for r in grown if r["perturbation"] != "push"] == list(csv.DictReader(f))
    assert not (carried / "eval" / "delay_0").exists(), "the kept rows' cells were not evaluated again"
    assert json.loads((carried / "robustness.json").read_text())["perturbations"] == ["failed_leg", "delay", "push"]
    # the report: a row per level and architecture, Welch p, the leg that matters most, a figure
    doc = tmp_path / "ROBUSTNESS.md"
    assert robustness.main([f"report={out}", f"doc={doc}"]) == 0
    text = doc.read_text()
    assert "evaluated on NVIDIA H200 (2026-12-23), 3 episodes each" in text
    assert "Not evaluated yet: weakness, locked_leg, push, obs_noise, mass, friction, ground (" in text
    assert "| flat | lf | centralized | 1 |" in text and "| flat | 2 | decentralized | 2 |" in text
    assert "the leg that costs most is" in text and (out / "robustness.png").stat().st_size > 1000
    with open(out / "levels.csv") as f:
        levels = list(csv.DictReader(f))
    assert len(levels) == 2 * (3 + 6) and all(float(r["low"]) <= float(r["mean"]) <= float(r["high"]) for r in levels)
    assert all(0 <= float(r["falls_welch_p"]) <= 1 or r["falls_welch_p"] == "nan" for r in levels)
    # the findings: each kind against the centralized controllers over all its levels, corrected for many tests
    assert "- **decentralized vs centralized, score**: not tested (a Welch test needs two controllers" in text


def test_the_ground_is_a_perturbation_whose_levels_are_evaluation_terrains_and_mass_and_friction_change_scores(
    tmp_path, monkeypatch
):
    import dataclasses

    robustness = importlib.import_module("hexnewton.study.robustness")
    for name, levels in (("ground", ("flat", "rough_005")), ("mass", (1.0, 3.0)), ("friction", (1.5, 0.2))):
        shorter = dataclasses.replace(robustness.PERTURBATIONS[name], levels=levels)  # two levels each, to be quick
        monkeypatch.setitem(robustness.PERTURBATIONS, name, shorter)
    study, out = _small_study(tmp_path), tmp_path / "grid"
    args = [
        f"study={study}",
        f"out={out}",
        "perturbations=ground,mass,friction",
        "episodes=2",
        "steps=25",
        "device=cpu",
    ]
    assert robustness.main(args) == 0
    with open(out / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    ground = [r for r in rows if r["perturbation"] == "ground"]
    assert {r["eval_terrain"] for r in ground} == {"flat", "rough_005"}
    assert (out / "eval" / "ground_rough_005" / "centralized_flat_s0_on_rough_005.csv").is_file()

    def score(perturbation: str, level: str) -> float:
        return next(
            float(r["mean_return"])
            for r in rows
            if (r["perturbation"], r["level"], r["controller"]) == (perturbation, level, "decentralized_flat_s0")
        )

    assert score("mass", "3.0") != pytest.approx(score("mass", "1.0"), abs=1e-3)
    assert score("friction", "0.2") != pytest.approx(score("friction", "1.5"), abs=1e-3)
    doc = tmp_path / "ROBUSTNESS.md"
    assert robustness.main([f"report={out}", f"doc={doc}"]) == 0
    assert "the ground that costs most is" in doc.read_text()


def test_a_grid_of_several_studies_compares_the_neighbour_graphs_each_study_trained(tmp_path):
    from hexnewton.rl.train import main as train

    robustness = importlib.import_module("hexnewton.study.robustness")
    logs = tmp_path / "logs"
    assert train(["task=hexapod_flat", "device=cpu", "num_envs=8", "max_iterations=1", "graph=two_sides",
                  f"log_root={logs}", "run_name=decentralized_s0"]) == 0  # fmt: skip
    graphs = tmp_path / "graphs"
    (graphs / "train" / "flat").mkdir(parents=True)
    shutil.copy(STUDY / "study.json", graphs / "study.json")
    shutil.copytree(logs / "hexapod_flat" / "decentralized_s0", graphs / "train" / "flat" / "decentralized_s0")
    study, out = _small_study(tmp_path), tmp_path / "grid"
    args = [f"study={study},{graphs}", f"out={out}", "perturbations=delay", "episodes=2", "steps=20", "device=cpu"]
    assert robustness.main(args) == 0
    with open(out / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["arch"] for r in rows} == {"centralized", "decentralized", "two_sides"}
    assert (out / "eval" / "delay_1" / "two_sides_flat_s0_on_flat.csv").is_file()
    doc = tmp_path / "ROBUSTNESS.md"
    assert robustness.main([f"report={out}", f"doc={doc}"]) == 0
    assert "| flat | 0 | two_sides | 1 |" in doc.read_text()
    with pytest.raises(ConfigError, match="are in more than one of the studies"):
        robustness.main([f"study={study},{study}", f"out={tmp_path / 'twice'}", "perturbations=delay", "device=cpu"])


def test_a_grid_needs_a_study_and_known_perturbations(tmp_path):
    robustness = importlib.import_module("hexnewton.study.robustness")
    from hexnewton.study.options import PERTURBATION_NAMES

    assert tuple(robustness.PERTURBATIONS) == PERTURBATION_NAMES, "the command line names every perturbation"
    with pytest.raises(ConfigError, match="has no study.json"):
        robustness.main([f"study={tmp_path}", "device=cpu"])
    accepted = "accepted: weakness, failed_leg, locked_leg, delay, push, obs_noise, mass, friction, ground"
    with pytest.raises(ConfigError, match=f"perturbations: unknown 'wind'.*{accepted}"):
        robustness.main([f"study={STUDY}", "perturbations=delay,wind"])
    with pytest.raises(ConfigError, match="holds no robustness grid"):
        robustness.main([f"report={tmp_path}"])


def test_falls_count_guarded_resets_and_the_half_fall_level_lies_between_the_grids_levels(tmp_path):
    from hexnewton.study.robustness import cell_result, fall_measure, half_fall_level, level_table

    def row(arch, seed, level, falls, guarded, score):
        return {
            "perturbation": "weakness",
            "train_terrain": "flat",
            "level": level,
            "arch": arch,
            "controller": f"{arch}_s{seed}",
            "episodes": "10",
            "falls": str(falls),
            "flips": str(falls // 2),
            "guarded_resets": str(guarded),
            "mean_return": str(score),
        }

    summary = [
        row(a, s, lv, f, g, 100 - 10 * f)
        for a in ("centralized", "decentralized")
        for s in range(2)
        for lv, f, g in (("1.0", 1, 1), ("0.5", 6, 2))
    ]
    table = level_table(summary)
    first = next(r for r in table if (r["arch"], r["level"]) == ("centralized", "1.0"))
    assert first["fall_share"] == pytest.approx(0.2) and first["controllers"] == 2
    rows = [r for r in table if r["arch"] == "centralized"]
    assert half_fall_level(rows, (1.0, 0.75, 0.5)) == pytest.approx(1.0 + (0.5 - 0.2) / (0.8 - 0.2) * (0.5 - 1.0))
    assert half_fall_level([r for r in rows if r["level"] == "1.0"], (1.0, 0.75, 0.5)) is None
    # where the body may touch the ground in the gait (the paper's episodes go on on it), a fall is a flip
    assert [fall_measure(p, swap) for p, swap in (("scaled", []), ("paper", []), ("paper", ["episode"]))] == [
        "falls",
        "flips",
        "falls",
    ]
    flips = next(r for r in level_table(summary, "flips") if (r["arch"], r["level"]) == ("centralized", "0.5"))
    assert flips["fall_share"] == pytest.approx((3 + 2) / 10)
    # a cell written before flips were recorded is evaluated again where the grid counts them, kept where not
    old = tmp_path / "old.csv"
    old.write_text("episode,return,length,distance,mean_velocity,end_reason,fell\n0,1.0,5,0.1,0.2,time_out,1\n")
    assert cell_result(old, "flips") is None and cell_result(old, "falls")["return"] == [1.0]
    # a threshold between the levels is said as one; half falling already at the first level is not
    from hexnewton.study.robustness import PERTURBATIONS, half_fall_sentence

    weakness = PERTURBATIONS["weakness"]
    assert half_fall_sentence(rows, weakness) == f"half the episodes fall at 0.75 ({weakness.unit})."
    at_once = [dict(r, fall_share=1.0) if r["level"] == "1.0" else r for r in rows]
    assert half_fall_sentence(at_once, weakness).startswith(
        "half the episodes fall already at the grid's first level, 1.0 (100% of them), so the falls do not tell"
    )
    assert half_fall_sentence([r for r in rows if r["level"] == "1.0"], weakness).endswith("at no level of the grid.")


def test_the_findings_keep_the_levels_that_survive_the_false_discovery_correction_with_their_direction():
    robustness = importlib.import_module("hexnewton.study.robustness")
    spread = np.linspace(-5, 5, 8)  # both kinds' controllers score alike, but at 0.35
    summary = []
    for level in (1.0, 0.75, 0.5, 0.35):
        for arch in ("centralized", "decentralized"):
            for seed in range(8):
                score = 100 + spread[seed] - (60 if (level, arch) == (0.35, "decentralized") else 0)
                falls = 2 if arch == "decentralized" else 9  # fewer falls at every level
                summary.append(
                    {
                        "perturbation": "weakness",
                        "train_terrain": "flat",
                        "level": level,
                        "arch": arch,
                        "mean_return": score,
                        "falls": falls + seed % 2,
                        "episodes": 10,
                        "guarded_resets": 0,
                    }
                )
    lines = robustness.findings(robustness.level_table(summary))
    text = "\n".join(lines)
    assert "score**: 1 of 4 levels differ" in text
    assert "weakness = 0.35, trained on flat: decentralized lower (score" in text
    assert "falls**: 4 of 4 levels differ" in text and text.count("decentralized fewer (falls 25% vs 95%") == 4


def test_the_share_kept_compares_what_a_perturbation_costs_apart_from_the_unperturbed_score():
    """Decentralized controllers that walk worse unperturbed (60 against 100) but lose less to a weakening (a fifth
    against a half) score lower at every level, and keep more of their own unperturbed score where weakened; a leg
    failure (a perturbation with no unperturbed level) is measured against the same unperturbed cells."""
    robustness = importlib.import_module("hexnewton.study.robustness")
    spread = np.linspace(0.97, 1.03, 8)
    summary = []
    for arch, base, weakened, failed in (("centralized", 100, 0.5, 0.3), ("decentralized", 60, 0.8, 0.3)):
        for seed in range(8):
            for perturbation, level, factor in (
                ("weakness", 1.0, 1),
                ("weakness", 0.5, weakened),
                ("failed_leg", 2, failed),
            ):
                summary.append(
                    {
                        "perturbation": perturbation,
                        "train_terrain": "flat",
                        "level": level,
                        "arch": arch,
                        "controller": f"{arch}_flat_s{seed}",
                        "mean_return": base * spread[seed] * factor * (1 + 0.01 * (seed % 3) * (level != 1.0)),
                        "falls": 0,
                        "episodes": 10,
                        "guarded_resets": 0,
                    }
                )
    table = {(r["perturbation"], r["level"], r["arch"]): r for r in robustness.level_table(summary)}
    unperturbed = table[("weakness", 1.0, "decentralized")]
    assert unperturbed["kept"] == pytest.approx(1.0) and np.isnan(unperturbed["kept_welch_p"])
    assert table[("weakness", 0.5, "centralized")]["kept"] == pytest.approx(0.5, abs=0.01)
    assert table[("weakness", 0.5, "decentralized")]["kept"] == pytest.approx(0.8, abs=0.01)
    assert table[("failed_leg", 2, "decentralized")]["kept"] == pytest.approx(0.3, abs=0.01)
    text = "\n".join(robustness.findings(list(table.values())))
    assert "**decentralized vs centralized, score**: 3 of 3 levels differ" in text
    assert "**decentralized vs centralized, share of the unperturbed score kept**: 1 of 2 levels differ" in text
    assert "weakness = 0.5, trained on flat: decentralized more (keeps 81% vs 50%" in text


def test_levels_fill_simulators_up_to_the_limit_which_a_height_field_caps_at_what_newton_sorts():
    robustness = importlib.import_module("hexnewton.study.robustness")
    from hexnewton.sim.scene import SORTED_CONTACTS_MAX_ENVS
    from hexnewton.study import profiles

    # 60 controllers x 100 episodes: 6000 envs a level, five levels to a simulator of 30720
    assert robustness.level_packs([0, 1, 2, 3, 4, 5], 60, 100, 30720) == [[0, 1, 2, 3, 4], [5]]
    assert robustness.level_packs([0, 1, 2], 60, 100, 5000) == [[0], [1], [2]], "a level too big is a pack of its own"
    args = {"envs_per_simulator": 30720}
    assert robustness.simulator_limit(args, profiles.evaluation_terrain("scaled", "flat")) == 30720
    rough = profiles.evaluation_terrain("scaled", "rough_010")
    assert robustness.simulator_limit(args, rough) == SORTED_CONTACTS_MAX_ENVS == 8191


def test_other_neighbour_graphs_are_compared_with_the_ring_and_several_grids_make_one_report(tmp_path):
    robustness = importlib.import_module("hexnewton.study.robustness")
    spread = np.linspace(-5, 5, 6)
    summary = []
    for level in ("1.0", "0.5"):
        for kind, offset in (("centralized", 0), ("decentralized", 0), ("two_sides", 40)):
            for seed in range(6):  # two_sides scores 40 above the ring and the centralized controllers at 0.5
                summary.append(
                    {
                        "perturbation": "weakness",
                        "train_terrain": "flat",
                        "level": level,
                        "arch": kind,
                        "controller": f"{kind}_s{seed}",
                        "mean_return": 100 + spread[seed] + (offset if level == "0.5" else 0),
                        "falls": seed % 3,
                        "flips": 0,
                        "episodes": 10,
                        "guarded_resets": 0,
                    }
                )
    table = robustness.level_table(summary)
    assert all(np.isnan(r["ring_welch_p"]) for r in table if r["arch"] in ("centralized", "decentralized"))
    assert next(r for r in table if (r["arch"], r["level"]) == ("two_sides", "0.5"))["ring_welch_p"] < 1e-6
    ring = "\n".join(robustness.findings(table, reference="decentralized"))
    assert "**two_sides vs the ring, score**: 1 of 2 levels differ" in ring and "decentralized vs" not in ring
    assert "weakness = 0.5, trained on flat: two_sides higher (score 140.0 vs 100.0" in ring
    # two grids, the second with the graph: one report, a part per grid, the ring's columns where a graph is
    grids = []
    for name, kinds in (
        ("scaled", ("centralized", "decentralized")),
        ("graphs", ("centralized", "decentralized", "two_sides")),
    ):
        out = tmp_path / name
        out.mkdir()
        rows = [r for r in summary if r["arch"] in kinds]
        with open(out / "summary.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        record = {"profile": "scaled", "swap": [], "study": name, "episodes": 10, "eval_terrain": "flat"}
        (out / "robustness.json").write_text(json.dumps(record | {"evaluations": [{"card": "cpu", "date": "x"}]}))
        grids.append(out)
    doc = tmp_path / "ROBUSTNESS.md"
    robustness.main([f"report={grids[0]},{grids[1]}", f"doc={doc}"])
    text = doc.read_text()
    assert text.count("## The grid ") == 2 and text.count("### weakness:") == 2
    assert text.count("| Welch p vs the ring |") == 1 and "Against the paper's neighbour ring:" in text
    assert all((out / "levels.csv").is_file() and (out / "robustness.png").is_file() for out in grids)


def test_the_report_says_which_friction_each_ground_has_and_what_the_friction_levels_replace():
    robustness = importlib.import_module("hexnewton.study.robustness")
    grounds = ["flat", "bumpy_2cm", "steps_4cm"]
    paper = {"profile": "paper", "swap": [], "eval_terrain": "flat"}
    friction = " ".join(robustness.friction_note("friction", paper, ["1.5", "0.2"]))
    assert "(flat, 10 in the paper profile)" in friction
    ground = " ".join(robustness.friction_note("ground", paper, grounds))
    assert "flat 10, bumpy_2cm 1, steps_4cm 1" in ground and "mix its relief with its friction" in ground
    # the paper profile's friction factor swapped to the scaled setting: friction 1 everywhere, nothing mixed
    swapped = " ".join(robustness.friction_note("ground", paper | {"swap": ["friction"]}, grounds))
    assert "flat 1, bumpy_2cm 1, steps_4cm 1" in swapped and "mix" not in swapped
    scaled = {"profile": "scaled", "swap": [], "eval_terrain": "flat"}
    assert "(flat, 1 in the scaled profile)" in " ".join(robustness.friction_note("friction", scaled, ["1.5"]))
    assert robustness.friction_note("weakness", paper, ["1.0"]) == []
