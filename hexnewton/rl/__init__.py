"""Learning: the centralized and neighbour-masked leg policies, PPO through rsl-rl (one learner, many learners on one
simulator, batched rollouts and updates), checkpoints. Imports the core and hexnewton.sim."""
