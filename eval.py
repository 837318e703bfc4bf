"""`python eval.py ...` is `python -m apex_jax.cli.eval ...`: score policies and baselines on the
evaluation suite with the paper's metrics (`--help` lists the flags)."""

from apex_jax.cli.eval import main

if __name__ == "__main__":
    main()
