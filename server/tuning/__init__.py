"""Bringing up a rig's loops: plant identification and PID auto-tuning (issue 16 items 4-5).

Not server/identification, which identifies *objects* touched in a session: this package
identifies the *rig* (modules, stack, sensors) once, at bring-up, and tunes its loops.

- excitation.py: a bounded PRBS of current on each side, through the safety supervisor;
- ticks.py: a run's tick times (plant time on a SimBoard, paced on a real board);
- sidemodel.py, fit.py: the gray-box stack model and its least-squares fit;
- profile.py: the station profile the simulator loads (drivers/sim/station.py);
- loops.py, design.py: each loop's frequency response on the identified plant and its loads,
  PI gains for stated margins, the predicted step response;
- relay.py: the model-free fallback (Astrom-Hagglund relay feedback);
- proposal.py: gains for every loop of every scheme, as JSON the console/API can apply.

Imports drivers and server.control only (layer: beside experiments and identification).
"""
