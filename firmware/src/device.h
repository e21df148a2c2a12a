/* The valve controller's state machine (docs/protocol.md, "Device semantics"): boot to exhaust,
 * arm/disarm, watchdog, clamps, the hop cycle (pressurise at the commanded stroke, PWM, exhaust
 * at lift-off, apex detection) and telemetry. Portable: the AVR main and the host test drive it. */
#ifndef HOPPER_DEVICE_H
#define HOPPER_DEVICE_H

#include "protocol.h"

typedef struct {
    int32_t stroke_um;      /* encoder stroke */
    int32_t body_height_um; /* IR body height (low-passed), or MISSING_I32 */
} sensors_t;

typedef struct {
    int32_t stroke_min_um, stroke_max_um; /* hard limits of a stroke command */
    int32_t duty_min_ppm, duty_max_ppm;   /* hard limits of a duty command */
    int32_t extended_stroke_um;           /* the leg fully extended (flight) */
    int32_t contact_margin_um;            /* touchdown: stroke below extended minus this */
    int32_t apex_margin_um;               /* apex: body this far below its maximum in flight */
    int32_t body_offset_um;               /* body height minus foot height at zero stroke */
    int32_t stroke_duty_ppm;              /* PWM duty in stroke mode */
    int32_t pressurise_stroke_um;         /* duty mode: the stroke at which the supply opens */
    uint32_t hop_timeout_us;              /* no apex within this: fault "stalled" */
    uint32_t max_pressurise_us;           /* supply open longer (no lift-off): fault "sensor"; 0: 300 ms */
    int32_t stroke_slack_um;              /* a stroke this far outside 0..extended: fault "sensor"; 0: 5 mm */
    uint16_t max_telemetry_hz;            /* what the serial line carries (<= 1000) */
    uint32_t device_id;
} device_params_t;

typedef void (*device_send_fn)(void *ctx, const uint8_t *bytes, size_t len);

typedef enum { PHASE_IDLE, PHASE_DESCENT, PHASE_STANCE, PHASE_PRESSURISE, PHASE_ASCENT } phase_t;

typedef struct {
    device_params_t p;
    msg_configure_t config;
    uint8_t armed, fault, valve;
    uint8_t sent_valve; /* the output in the last telemetry sample: a change is sent at its tick */
    /* The supply's PWM below duty 1, followed edge by edge from the supply's opening (Timer1's
     * phase, with no division in the tick): on or off, the last edge and the next. */
    uint8_t pwm_active, pwm_on;
    uint32_t pwm_on_us, pwm_edge_us, pwm_next_edge_us;
    uint16_t tx_seq;
    uint32_t last_frame_us, next_telemetry_us, hop_start_us;
    phase_t phase;
    uint8_t have_pending, have_current;
    msg_command_t pending, current;
    int32_t duty_ppm;
    uint32_t touchdown_us, liftoff_us, pressurise_us;
    int32_t min_stroke_um; /* the least stroke of this stance (the bottom of the compression) */
    int32_t max_body_um;
    uint32_t max_body_us;
    uint32_t rx_rejected, tx_frames;
    device_send_fn send;
    void *ctx;
    frame_decoder_t decoder;
} device_t;

/* Boots: disarmed, valve exhausted, default configuration (500 Hz or the line's limit, 200 ms,
 * stroke control within the hard limits). */
void device_init(device_t *d, const device_params_t *p, device_send_fn send, void *ctx, uint32_t now_us);
/* One received byte (from the UART); frames are handled at their delimiter. */
void device_receive(device_t *d, uint8_t byte, uint32_t now_us);
/* The periodic work (call at least every millisecond): watchdog, hop cycle, telemetry. */
void device_tick(device_t *d, uint32_t now_us, const sensors_t *s);
/* The PWM duty (ppm) of the supply while the commanded valve is "supply". */
int32_t device_supply_duty_ppm(const device_t *d);
/* The PWM period (us) of the supply: Timer1 at 50 Hz (main_avr.c's PWM_TOP). */
#define PWM_PERIOD_US 20000u
/* The valve as the outputs drive it after the last tick (what telemetry reports): the commanded
 * valve, but exhaust in the PWM's off phase, each period starting on-time first at the supply's
 * opening (an on-time of at least 1 us: Timer1's shortest pulse). */
uint8_t device_output_valve(const device_t *d);

/* The IR sensor's reading path: the curve height_um = k / (adc - adc0) + bias_um, the median of
 * the last three good readings (one glitch, which the curve turns into metres near adc0, passes
 * nothing of itself: it would make a false apex), then a first-order low-pass (alpha 1/6: about
 * 30 Hz at 1 kHz). A reading at or below adc0, or above max_um (the sensor's range; 0: none), is
 * out of range; after IR_STALE_READINGS of them in a row the height is MISSING_I32 (a lost sensor
 * is not reported as a frozen height), and the filter restarts from the next good reading. */
#define IR_STALE_READINGS 20u
typedef struct {
    int32_t k, bias_um;
    int16_t adc0;
    int32_t max_um;
} ir_curve_t;
typedef struct {
    int32_t filtered_um;
    uint16_t bad_in_a_row;
    int32_t raw_um[3]; /* the last good readings, newest last */
    uint8_t raw_count;
} ir_filter_t;
void ir_filter_init(ir_filter_t *f);
/* One conversion's ADC value; returns the filtered height or MISSING_I32. */
int32_t ir_filter_update(ir_filter_t *f, const ir_curve_t *c, int16_t adc);

#endif
