r"""The paper's protocol in one command: train {centralized, decentralized} x seeds x {flat, rough_010}, then
evaluate every final controller for N episodes on flat, rough_005, rough_010 and rough_015 (and, in the paper profile,
on bumpy_2cm and bumpy_4cm, uneven at the robot's scale: docs/TERRAINS.md), every controller from the same N starts.

    python scripts/study.py device=cuda                                   # the scaled profile: 60 controllers
    python scripts/study.py device=cuda profile=paper out=results/study_paper          # the original's set-up
    python scripts/study.py device=cuda profile=paper swap=ppo train_terrains=flat seeds=8 out=results/ablation/ppo
    python scripts/study.py device=cuda profile=paper variants=ppo,episode,robot,friction,map train_terrains=flat \
        seeds=8 out=results/ablation          # five variants trained at once, each in results/ablation/<variant>
    python scripts/study.py device=cpu seeds=2 total_env_steps=4096 num_envs=8 episodes=2 env.episode_length=50 \
        out=/tmp/smoke

Profiles (hexnewton.study.profiles): ``scaled`` (tasks hexapod_flat / hexapod_rough, many envs per learner,
deterministic evaluation from starts moved by up to eval_joint_noise=0.05 rad per joint) and ``paper``
(hexapod_flat_paper / hexapod_rough_paper: the original's PPO regime, robot, terminations, drop reset, friction, untiled
map, stochastic evaluation). ``swap=`` takes the named factors (ppo, episode, robot, friction, map, evaluation) from the
other profile: the factor ablation; ``variants=`` (factors joined by '+', variants by ',') makes one study per variant
in out/<variant>, all their learners trained at once (each as its own study would train it). ``train_from=DIR``
evaluates the controllers another study trained (a variant that only changes the evaluation), refusing them if they were
trained otherwise than this variant would train them.

The learners of one training terrain and architecture share one simulator (hexnewton.rl.multi), and every terrain's
and architecture's simulator trains at once (on CUDA each on its own stream, so that their small steps overlap on the
GPU); by default the learners' PPO updates run one after another, which keeps each learner bit-identical to
training it alone, and batched_updates=true runs the updates of the learners of one simulator as one vmapped
computation (hexnewton.rl.batched_update); evaluation runs every controller's
episodes of one terrain in one simulator. Results go to <out>/: train/<terrain>/<arch>_s<seed>/ (checkpoints,
progress.csv), eval/<arch>_<terrain>_s<seed>_on_<eval terrain>.csv, summary.csv and study.json (settings and
time per phase). Rerunning resumes: finished controllers and evaluations are kept, unfinished ones continue; a call
whose profile, swapped factors, overrides or evaluation settings differ from those the study was started with is
refused, naming both. A study may be made in several calls (archs=centralized on one device, archs=decentralized on
another); a call with nothing left to train or evaluate (device=cpu will do) only writes summary.csv and adds no
call to study.json. gpus=N spreads the learners over N processes, one per GPU (cuda:0..N-1), before the evaluation.
Then: python scripts/report.py study=<out>
"""

from __future__ import annotations

import time

_STARTED = time.perf_counter()  # before the heavy imports: a call's wall-clock time includes them

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.study.options import STUDY_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, STUDY_OPTIONS, config=True)

from hexnewton.study import protocol  # noqa: E402

if __name__ == "__main__":
    run_cli(lambda argv: protocol.main(argv, started=_STARTED), STUDY_OPTIONS, config=True)
