"""`apex_jax.maps`, the mapping kernels' import path from before the package had wings: the same
module object as `apex_jax.core.maps` (`from apex_jax import maps; maps.update(...)`)."""

import sys

from apex_jax.core import maps as _maps

sys.modules[__name__] = _maps
