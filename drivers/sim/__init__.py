"""The physics of the thermal teleoperator: materials, contact, conduction, Peltier, sensors.

materials (catalogue) -> contact (analytic references), lumped (seed eqs. 8-13), network (exact
RC-network stepping), conduction (objects and fingertip), peltier (Table I module), sensors ->
plant (both sides assembled) -> board (SimBoard, a drivers.base.Board) and batch (many plants).
Models, sources and validation: docs/simulator.md. Imports nothing from `server`.
"""
