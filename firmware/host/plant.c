#include "plant.h"

#define KELVIN 273.15
#define ALPHA_V_PER_K 0.01252
#define R_OHM 1.002
#define K_W_PER_K 0.0585
#define C_FACE_J_PER_K 0.8
#define G_FINGER_W_PER_K 0.02
#define T_FINGER_K (34.0 + KELVIN)
#define C_SINK_J_PER_K 50.0
#define G_SINK_W_PER_K 1.0
#define T_AIR_K (25.0 + KELVIN)
#define MAX_STEP_S 1e-4

void plant_init(plant_channel *p) {
    p->face_k = 30.0 + KELVIN;
    p->sink_k = T_AIR_K;
    p->current_a = p->voltage_v = p->flux_w = 0.0;
}

static void step(plant_channel *p, double duty, double supply_v, double dt) {
    double tc = p->face_k, th = p->sink_k;
    double applied = duty * supply_v;
    double i = (applied - ALPHA_V_PER_K * (th - tc)) / R_OHM; /* V = alpha dT + I R */
    double qc = ALPHA_V_PER_K * i * tc - 0.5 * i * i * R_OHM - K_W_PER_K * (th - tc);
    double qh = ALPHA_V_PER_K * i * th + 0.5 * i * i * R_OHM - K_W_PER_K * (th - tc);
    double from_finger = G_FINGER_W_PER_K * (T_FINGER_K - tc);
    p->face_k += (from_finger - qc) / C_FACE_J_PER_K * dt;
    p->sink_k += (qh - G_SINK_W_PER_K * (th - T_AIR_K)) / C_SINK_J_PER_K * dt;
    p->current_a = i;
    p->voltage_v = applied;
    p->flux_w = from_finger; /* master sign: heat from the finger into the display */
}

void plant_step(plant_channel *p, double duty, double supply_v, double dt_s) {
    while (dt_s > 0) {
        double dt = dt_s < MAX_STEP_S ? dt_s : MAX_STEP_S;
        step(p, duty, supply_v, dt);
        dt_s -= dt;
    }
}
