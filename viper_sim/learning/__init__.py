"""What only training needs: the privileged critic, discrete SAC, replay, rollout workers
(Ray), the DAgger imitation warm start, checkpoints and the training loop.

It imports ``viper_sim.planners`` (the policy network lives there); planners never
import this package.
"""
