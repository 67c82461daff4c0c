"""The toolkit from Gymnasium: a random agent and the obstacle-blind ``baseline`` driven through the environment
``mpc_track/Tracking-v0`` on the trap families, without and with the safety shield as a wrapper (collisions,
the filter's corrections, the tracking cost).

    pip install "mpc-track[gym]"
    python examples/11_gymnasium_shield.py [--families on-path,field,gate,crossing,waypoints] [--seeds 2] [--steps N]

The first run solves each scenario's GPI policy and its failure probability (seconds to a few tens of seconds a
scenario, cached after). ``python lab/parts/gym.py`` runs the same study on the report cases.
"""

import argparse
import os

import gymnasium
import numpy as np

import mpc.gym  # registers mpc_track/Tracking-v0

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("--families", default="on-path,field,gate,crossing,waypoints")
p.add_argument("--instance", type=int, default=0)
p.add_argument("--seeds", type=int, default=2)
p.add_argument("--steps", type=int, default=int(os.environ.get("MPC_EXAMPLE_STEPS", 0)) or None)
args = p.parse_args()

families = args.families.split(",")
# -- the Gymnasium loop, written out once: a random agent under the wrapper
env = gymnasium.make("mpc_track/Tracking-v0", family=families[0], instance=args.instance, steps=args.steps)
shielded = mpc.gym.ShieldWrapper(env)  # eps=1e-5, horizon=20: the wrapper's defaults
obs, info = shielded.reset(seed=0)
rng = np.random.default_rng(0)
done, total = False, 0.0
while not done:
    action = rng.uniform(env.action_space.low, env.action_space.high)  # any agent: a learned one, a keyboard
    obs, reward, terminated, truncated, info = shielded.step(action)
    total += float(reward)
    done = terminated or truncated
print(f"{families[0]}/{args.instance}, one random episode under the wrapper: return {total:.1f}, {info['shield']}")

# -- both agents on each trap family, each episode without the wrapper and with it (the same noise)
print(f"{'case':14s} {'agent':9s} {'collided (plain -> shielded)':>29s} {'corrections':>12s} {'cost change':>12s}")
for family in families:
    env = gymnasium.make(
        "mpc_track/Tracking-v0", family=family, instance=args.instance, steps=args.steps, terminate_on_collision=False
    )
    shielded = mpc.gym.ShieldWrapper(env)
    for name in ("random", "baseline"):
        plain, wrapped = [], []
        for seed in range(args.seeds):
            for target, runs in ((env, plain), (shielded, wrapped)):
                agent = mpc.gym.RandomAgent(env, seed) if name == "random" else mpc.gym.policy(name, env)
                runs.append(mpc.gym.run_episode(target, agent, seed))
        m = mpc.gym.filter_metrics(plain, wrapped)
        runs_text = f"{m['runs_with_violation_without']} -> {m['runs_with_violation_with']} of {m['episodes']}"
        print(
            f"{family + '/' + str(args.instance):14s} {name:9s} {runs_text:>29s} "
            f"{m['corrections_per_episode']:12.1f} {100 * m['cost_change_median']:+11.1f}%"
        )
