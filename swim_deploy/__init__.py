"""Deployment library: how one policy checkpoint turns scenes into command sequences.

``virtual_rollout`` is the heart of SWIM (Sec. III-B of the paper): the policy is queried on the
*simulated* scene, the first K of each H-step chunk are executed in simulation, and the executed
commands are concatenated into the open-loop sequence U. The dataflow nodes are thin wrappers.
"""
