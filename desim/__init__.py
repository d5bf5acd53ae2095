"""gastwin's plant and its twin: a SimPy discrete-event simulation of a gas-station yard.

See :mod:`desim.sim` for the plant, :mod:`desim.scenario` for scenarios and
``python -m desim.scenario --help`` for the command line.
"""

__version__ = "0.1.0"
