r"""Throughput benchmark: simulation alone (random actions) and full PPO training, per env count.

    python scripts/benchmark.py mode=sim device=cuda num_envs=1024,4096,16384,65536 \
        out=benchmarks/results/cpu/sim.json
    python scripts/benchmark.py mode=train arch=centralized,decentralized device=cuda ...
    python scripts/benchmark.py mode=sweep device=cuda num_envs=16384 steps=100 iterations=3  # sim, then
        # both architectures' training, on one simulator: one build, and each train record's fraction of that sim
    python scripts/benchmark.py mode=update device=cuda num_envs=4096 repeats=5 ppo.num_mini_batches=16  # update
    python scripts/benchmark.py mode=learners device=cuda learners=30 num_envs=1024 iterations=2  # one simulator
    python scripts/benchmark.py mode=study device=cuda tasks=hexapod_flat_paper,hexapod_rough_paper learners=30 \
        num_envs=16 ppo.num_steps_per_env=64  # the study's layout: one simulator per task and architecture, at once
    python scripts/benchmark.py mode=policy device=cuda num_envs=16384  # actor fwd+bwd cost
    python scripts/benchmark.py mode=act device=cuda task=hexapod_flat_paper learners=15 num_envs=64 repeats=200 \
        # one learner group's act per control step: batched forward over the learners against vmap's
    python scripts/benchmark.py mode=legs device=cuda num_envs=131072  # ways to multiply the six leg networks
    python scripts/benchmark.py mode=profile device=cuda num_envs=16384 iterations=2  # where the time goes
    python scripts/benchmark.py mode=launches device=cpu task=hexapod_flat_paper num_envs=4 steps=20 \
        env.solver.use_cuda_graph=false  # Warp launches per control step: the nodes of its CUDA graph
    python scripts/benchmark.py mode=determinism device=cuda num_envs=4096 iterations=20 repeats=3
    python scripts/benchmark.py mode=perturbations device=cuda num_envs=16384  # the simulation with each
        # perturbation on, and all at once, against all off
    python scripts/benchmark.py mode=robustness device=cuda study=results/study \
        perturbations=weakness,push,obs_noise,mass,friction,ground  # the robustness grid, from nothing evaluated
    python scripts/benchmark.py mode=evaluation device=cuda study=results/study_paper eval_terrain=rough_010 \
        episodes=100 steps=128  # the study's evaluation on one terrain: the loop, the policy, the simulation
    python scripts/benchmark.py mode=differentiable device=cuda num_envs=1024 horizon=32 \
        controller=results/study/train/flat/centralized_s0/model_157.pt steps=100  # gradients through the
        # physics: forward against forward + backward, and a controller's walk there against MuJoCo Warp's
    python scripts/benchmark.py out=benchmarks/results/h100/throughput.png \
        plot=benchmarks/results/h100/throughput_sim.json,benchmarks/results/h100/throughput_train.json  # from records

Each record is appended to the JSON file as soon as it is measured, so an interrupted run keeps what it
had. Kernel compilation and graph capture (``compile_s``) are timed apart from the steady state.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hexnewton.cli import help_if_asked, run_cli  # noqa: E402
from hexnewton.study.options import BENCHMARK_OPTIONS  # noqa: E402

help_if_asked(__name__, __doc__, BENCHMARK_OPTIONS, config=True)

from hexnewton.study import benchmark  # noqa: E402

if __name__ == "__main__":
    run_cli(benchmark.main, BENCHMARK_OPTIONS, config=True)
