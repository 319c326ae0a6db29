"""The control loop: the DEP controller, the loop and its cycle record, the tunables, operator requests and jogging."""
