# The stable-baselines3 side of `make-paper bench sac` and of the Pendulum learning check,
# for side-by-side numbers. Not a dependency: run it in a throwaway venv.
#
#   python3 -m venv /tmp/sb3 && /tmp/sb3/bin/pip install stable-baselines3 gymnasium
#   /tmp/sb3/bin/python sb3_pendulum.py speed 1     # training steps/s, 1 thread (2000 steps after warm-up)
#   /tmp/sb3/bin/python sb3_pendulum.py speed 1 64,64 64   # the same with [64, 64] networks and batch 64
#   /tmp/sb3/bin/python sb3_pendulum.py curve 0     # mean of 10 deterministic episodes every 1k steps, seed 0
import sys, time, json
import numpy as np, torch, gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
mode = sys.argv[1]
if mode == "speed":
    threads = int(sys.argv[2]); torch.set_num_threads(threads)
    env = gym.make("Pendulum-v1")
    hidden = [int(w) for w in sys.argv[3].split(",")] if len(sys.argv) > 3 else [256, 256]
    batch = int(sys.argv[4]) if len(sys.argv) > 4 else 256
    model = SAC("MlpPolicy", env, seed=0, verbose=0, device="cpu", batch_size=batch, policy_kwargs={"net_arch": hidden})
    model.learn(300)  # warm-up past learning_starts
    t = time.time(); model.learn(2000, reset_num_timesteps=False); dt = time.time() - t
    print(json.dumps({"threads": threads, "hidden": hidden, "batch_size": batch, "steps": 2000, "seconds": dt, "steps_per_s": 2000 / dt}))
else:
    seed = int(sys.argv[2]); torch.set_num_threads(1)
    env = gym.make("Pendulum-v1"); eval_env = gym.make("Pendulum-v1")
    model = SAC("MlpPolicy", env, seed=seed, verbose=0, device="cpu")
    curve = []
    for k in range(1, 16):
        model.learn(1000, reset_num_timesteps=False)
        m, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
        curve.append(round(float(m)))
    print(json.dumps({"seed": seed, "curve": curve}))
