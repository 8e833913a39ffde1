"""Gymnasium environments of the cooperative carry (extra `gym`: gymnasium >= 1.0).

`import dar_mujoco.gym` registers `dar_mujoco/DualArmCarry-v0`:

    gymnasium.make("dar_mujoco/DualArmCarry-v0", scenario="paper-consistent", residual="dsc",
                   control_steps_per_action=10, overrides={"time.duration": 2.0})
    gymnasium.make_vec("dar_mujoco/DualArmCarry-v0", num_envs=1024,
                       vectorization_mode="vector_entry_point", vary={"robot.payload_mass": "uniform:0.5:4"})

The single environment (dar_mujoco.gym.env.DualArmCarryEnv) runs one simulation through the
closed loop of `dar run` (dar_mujoco.loop.driver.Stepper on the mujoco plant); the vector
environment (dar_mujoco.gym.vector.DualArmCarryVectorEnv) steps all of its simulations as one
batch of mujoco's batch engine (dar_mujoco.loop.batch.BatchPlant). Action, observation, reward
and episode ends are those of dar_mujoco.gym.env (and README.md, "Gymnasium environments").
Importing this module imports gymnasium and nothing that imports mujoco, so that a
render_mode="rgb_array" environment can still choose the OpenGL backend (tools.gl).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "dar_mujoco/DualArmCarry-v0"

if ENV_ID not in registry:
    register(
        id=ENV_ID,
        entry_point="dar_mujoco.gym.env:DualArmCarryEnv",
        vector_entry_point="dar_mujoco.gym.vector:DualArmCarryVectorEnv",
    )

__all__ = ["ENV_ID"]
