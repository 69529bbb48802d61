"""`python -m c2e_jax.train ...` (see `c2e_jax.train.driver`)."""

from c2e_jax.train.driver import main

raise SystemExit(main())
