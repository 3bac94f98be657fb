#include "app.h"

#include <math.h>

#include "hal.h"

/* Current loop (MODE_CURRENT): a PI whose output is volts across the module, turned into a
 * duty by the supply voltage, so its gains hold for any supply. A Peltier module is an R of
 * ~1 ohm in series with its Seebeck EMF (drivers/sim/peltier.py eq. 3): per step the loop
 * corrects (KP + KI dt) / R = 0.45 of the error at dt = 1 ms; dt is capped at 1 ms so a late
 * pass (a starved host process, a long ISR) cannot wind the integral up into an overshoot. */
#define KP_V_PER_A 0.25f
#define KI_V_PER_AS 200.0f
#define MAX_DT_S 1e-3f

void tt_app_init(tt_app *app) {
    tt_identity id;
    hal_init(&id);
    tt_board_init(&app->board, &id);
    for (int i = 0; i < MAX_CHANNELS; i++) {
        app->drive[i] = (tt_setpoint){MODE_OFF, 0.0f};
        app->integral[i] = 0.0f;
        app->last_current_a[i] = 0.0f;
        hal_pwm_set((uint8_t)i, 0.0f);
    }
    app->last_us = hal_micros();
}

static float clamp(float x, float bound) { return x > bound ? bound : (x < -bound ? -bound : x); }

static void apply_drive(tt_app *app, uint8_t ch, float dt_s) {
    const tt_setpoint *sp = &app->drive[ch];
    float supply_v = hal_supply_v();
    float max_v = app->board.id.channel[ch].max_voltage_v;
    float duty = 0.0f;
    switch (sp->mode) {
    case MODE_PWM: duty = sp->value; break;
    case MODE_VOLTAGE: duty = sp->value / supply_v; break;
    case MODE_CURRENT: {
        float err = sp->value - app->last_current_a[ch];
        float dt = dt_s < MAX_DT_S ? dt_s : MAX_DT_S;
        app->integral[ch] = clamp(app->integral[ch] + KI_V_PER_AS * err * dt, max_v);
        duty = clamp(KP_V_PER_A * err + app->integral[ch], max_v) / supply_v;
        break;
    }
    default: app->integral[ch] = 0.0f; break;
    }
    hal_pwm_set(ch, clamp(duty, 1.0f));
}

void tt_app_step(tt_app *app) {
    tt_board *b = &app->board;
    uint8_t rx[64];
    size_t n;
    while ((n = hal_uart_read(rx, sizeof rx)) > 0) tt_board_receive(b, rx, n, hal_micros());
    uint32_t now = hal_micros();
    float dt_s = (float)(now - app->last_us) * 1e-6f;
    app->last_us = now;
    tt_board_tick(b, now);
    tt_sample samples[MAX_CHANNELS];
    bool sampled = tt_board_telemetry_slot(b, now);
    for (uint8_t i = 0; i < b->id.n_channels; i++) {
        hal_adc_sample(i, &samples[i]);
        if (isfinite(samples[i].current_a)) app->last_current_a[i] = samples[i].current_a;
    }
    if (sampled) tt_board_send_telemetry(b, samples); /* may turn a faulty channel off */
    tt_setpoint drive[MAX_CHANNELS];
    if (tt_board_pop_drive(b, drive)) {
        for (uint8_t i = 0; i < b->id.n_channels; i++) {
            if (drive[i].mode != app->drive[i].mode) app->integral[i] = 0.0f;
            app->drive[i] = drive[i];
        }
    }
    for (uint8_t i = 0; i < b->id.n_channels; i++) apply_drive(app, i, dt_s);
    const uint8_t *p;
    while ((n = tt_board_peek_tx(b, &p)) > 0) {
        size_t sent = hal_uart_write(p, n);
        tt_board_consume_tx(b, sent);
        if (sent < n) break; /* TX full: the rest goes next pass */
    }
    if (!sampled && b->tx_len == 0) hal_idle();
}
