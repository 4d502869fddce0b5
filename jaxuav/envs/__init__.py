"""The environments, each on the contract of `jaxuav.env.protocol`: the 3D multi-UAV world
(`jaxuav.envs.uav`) and a small 2D rendezvous task (`jaxuav.envs.rendezvous`). Each is
registered by name in `jaxuav.registry`."""
