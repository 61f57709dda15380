"""The pure search core: grid, CIM, prediction, costs, DMPC planner, baselines, merge, repair.

numpy/scipy functions and small classes over arrays: no sockets, no clock reads, no
logging set-up. Time and randomness come in as arguments.
"""
