import os
import warnings

import jax

jax.config.update("jax_enable_x64", True)
warnings.filterwarnings("ignore", category=FutureWarning, module="arviz")

# No test writes into the user's compilation cache: the CLI's cache stays off in-process;
# tests/test_cache.py switches it on only in subprocesses with a temporary XDG_CACHE_HOME.
os.environ["CEMBOND_NO_CACHE"] = "1"
