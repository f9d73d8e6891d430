"""The virtual engine's physics, apart from any bus: air path, cylinder (gasoline or the Chapter 4
diesel), exhaust, sensors and lean-NOx trap, stepped on commands in simulated time.

Nothing here knows CAN, frames or E2E (``hil_sim.node`` does); the modules import only the
scenario types, ``hil_sim.diesel`` and each other. Import from the submodules: this package
re-exports nothing, so ``hil_sim.scenario`` can use ``hil_sim.model.transitions`` without
importing the rest.
"""
