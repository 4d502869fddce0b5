"""Adapters between `UAVEnv` (or any env of the jaxuav contract) and other multi-agent APIs.

`to_pettingzoo(env, params=None, seed=0)`: a PettingZoo `ParallelEnv` (extra: jaxuav[pettingzoo]).
`to_jaxmarl(env, params=None)`: a JaxMARL `MultiAgentEnv`, and `from_jaxmarl(env)`: a
continuous-action JaxMARL env on the jaxuav contract (extra: jaxuav[jaxmarl]).
Importing this package needs no extra; each adapter imports its library on first use.
"""

__all__ = ["from_jaxmarl", "to_jaxmarl", "to_pettingzoo"]


def __getattr__(name: str):
    # Module-level attribute hook: pettingzoo is imported only when the adapter is asked for.
    if name == "to_pettingzoo":
        from jaxuav.adapters.pettingzoo import to_pettingzoo

        return to_pettingzoo
    if name in ("to_jaxmarl", "from_jaxmarl"):  # likewise jaxmarl
        from jaxuav.adapters.jaxmarl import from_jaxmarl, to_jaxmarl

        return to_jaxmarl if name == "to_jaxmarl" else from_jaxmarl
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
