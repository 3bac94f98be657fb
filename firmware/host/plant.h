/* A small plant for the native build: one Peltier module per channel between a face plate
 * (the contact face, touched by a finger or an object) and a heat sink, so the firmware's
 * current loop, limits and telemetry see physical values.
 *
 * Module (drivers/sim/peltier.py, from the seed's Table I and eqs. 16-17): alpha 0.01252 V/K,
 * R 1.002 ohm, K 0.0585 W/K; energy balance (Mechanical Engineers' Handbook, 3rd ed., vol. 4,
 * ch. 12, p. 422), Tc the face, Th the sink, absolute temperatures, I > 0 cooling the face:
 *   Qc = alpha I Tc - I^2 R / 2 - K (Th - Tc),  Qh = alpha I Th + I^2 R / 2 - K (Th - Tc),
 *   V  = alpha (Th - Tc) + I R.
 * Face: 0.8 J/K (two 15 x 15 x 0.6 mm alumina plates' share and a contact plate, as
 * drivers/sim/plant.py), 0.02 W/K to a 34 degC finger; sink: 50 J/K, 1 W/K to 25 degC air.
 * Forward Euler in steps of at most 100 us (the face's time constant is ~10 s: stable). */
#ifndef TT_PLANT_H
#define TT_PLANT_H
#include <stdint.h>

typedef struct {
    double face_k, sink_k, current_a, voltage_v, flux_w;
} plant_channel;

void plant_init(plant_channel *p);
/* Advance dt_s with the bridge at `duty` of `supply_v`. */
void plant_step(plant_channel *p, double duty, double supply_v, double dt_s);
#endif
