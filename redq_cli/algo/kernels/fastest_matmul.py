"""`--kernels fastest-matmul`: the plain update on networks whose products take the fastest path.

The update, its networks and its backward are autograd's (updates/redq.py, updates/crossq.py,
algo/nets.py); only the networks' `products` differ: matmul_path.py's `FastestProducts`, which runs
each product shape on oneDNN or MKL, whichever a short measurement found faster on this CPU kind.
fp32 only (it chooses between fp32 paths; elsewhere than a CPU its products are torch's own), and
not with --compile.
"""

from __future__ import annotations

from types import ModuleType

from redq_cli.algo.kernels import KernelChoice
from redq_cli.algo.kernels.matmul_path import MATMUL_PATHS_FILE, default_products, use_products
from redq_cli.algo.nets import CriticEnsemble
from redq_cli.algo.updates.parts import Implementation, Parts, plain_parts


def fastest_matmul_parts(agent, algorithm: ModuleType) -> Parts:
    """The algorithm's own parts, its networks (targets included) on the measured products."""
    use_products(default_products(), agent.policy, agent.critic_ensemble, agent.target_ensemble)
    return plain_parts(agent, algorithm)


def describe(cfg, choice: KernelChoice) -> str:
    return (
        "fastest-matmul: autograd, each matrix-product shape on oneDNN or MKL, whichever a "
        f"short measurement found faster on this CPU kind (kernels/matmul_path.py; the choices "
        f"are in the user cache folder's {MATMUL_PATHS_FILE}); {choice.why}"
    )


FASTEST_MATMUL = Implementation("fastest-matmul", CriticEnsemble, fastest_matmul_parts, describe)
