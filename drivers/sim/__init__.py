"""The physics of the thermal teleoperator: materials, contact, conduction, Peltier, sensors."""
