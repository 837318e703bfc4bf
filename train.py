"""`python train.py ...` is `python -m apex_jax.cli.train ...`: train APEX's action policy with PPO
on the batched simulator (`--help` lists the flags)."""

from apex_jax.cli.train import main

if __name__ == "__main__":
    main()
