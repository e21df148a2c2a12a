/* The valve controller's state machine (see device.h). */
#include "device.h"

#include <string.h>

static void send_msg(device_t *d, uint8_t kind, const uint8_t *payload, size_t len) {
    uint8_t frame[PROTO_MAX_FRAME];
    size_t n = frame_encode(kind, d->tx_seq++, payload, len, frame);
    if (n) {
        d->send(d->ctx, frame, n);
        d->tx_frames++;
    }
}

static void ack(device_t *d, uint8_t kind, uint16_t seq, uint8_t status) {
    msg_ack_t a = {kind, status, seq};
    uint8_t buf[PROTO_MAX_PAYLOAD];
    send_msg(d, KIND_ACK, buf, msg_pack_ack(&a, buf));
}

/* A device time as sent: a clock reading of exactly MISSING_U32 goes out 1 us earlier, so that
 * MISSING stays unambiguous (docs/protocol.md). */
static uint32_t stamp(uint32_t t_us) { return t_us == MISSING_U32 ? MISSING_U32 - 1u : t_us; }

static int32_t clamp32(int32_t v, int32_t lo, int32_t hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* Clamps a configuration to the ranges of docs/protocol.md; returns 1 if a value changed. */
static int clamp_config(const device_t *d, msg_configure_t *c) {
    msg_configure_t in = *c;
    if (c->telemetry_rate_hz) c->telemetry_rate_hz = (uint16_t)clamp32(c->telemetry_rate_hz, 10, d->p.max_telemetry_hz);
    c->watchdog_ms = (uint16_t)clamp32(c->watchdog_ms, 50, 2000);
    int32_t lo = c->control_variable ? d->p.duty_min_ppm : d->p.stroke_min_um;
    int32_t hi = c->control_variable ? d->p.duty_max_ppm : d->p.stroke_max_um;
    int32_t a = clamp32(c->control_min, lo, hi), b = clamp32(c->control_max, lo, hi);
    c->control_min = a < b ? a : b;
    c->control_max = a < b ? b : a;
    return memcmp(&in, c, sizeof in) != 0;
}

static void make_safe(device_t *d) {
    d->armed = 0;
    d->valve = VALVE_EXHAUST;
    d->phase = PHASE_IDLE;
    d->have_pending = 0;
}

static void raise_fault(device_t *d, uint8_t code, uint32_t now_us, uint16_t detail) {
    make_safe(d);
    d->fault = code;
    msg_fault_t f = {code, VALVE_EXHAUST, stamp(now_us), detail};
    uint8_t buf[PROTO_MAX_PAYLOAD];
    send_msg(d, KIND_FAULT, buf, msg_pack_fault(&f, buf));
}

void device_init(device_t *d, const device_params_t *p, device_send_fn send, void *ctx, uint32_t now_us) {
    memset(d, 0, sizeof *d);
    d->p = *p;
    d->send = send;
    d->ctx = ctx;
    if (d->p.max_telemetry_hz == 0 || d->p.max_telemetry_hz > 1000) d->p.max_telemetry_hz = 1000;
    if (d->p.max_telemetry_hz < 10) d->p.max_telemetry_hz = 10; /* a slow line: the protocol's least */
    if (!d->p.max_pressurise_us) d->p.max_pressurise_us = 300000u;
    if (d->p.stroke_slack_um <= 0) d->p.stroke_slack_um = 5000;
    if (d->p.pressurise_stroke_um <= 0) d->p.pressurise_stroke_um = d->p.stroke_min_um;
    d->config.telemetry_rate_hz = d->p.max_telemetry_hz < 500 ? d->p.max_telemetry_hz : 500;
    d->config.watchdog_ms = 200;
    d->config.control_variable = 0;
    d->config.control_min = p->stroke_min_um;
    d->config.control_max = p->stroke_max_um;
    d->last_frame_us = now_us;
    d->next_telemetry_us = now_us;
    frame_decoder_init(&d->decoder);
    make_safe(d);
    d->sent_valve = d->valve;
}

/* The PWM duty of the current command: its control in duty mode, the fixed one in stroke mode. */
static void use_current(device_t *d) {
    d->duty_ppm = d->config.control_variable ? d->current.control : d->p.stroke_duty_ppm;
}

static void take_pending(device_t *d) {
    d->current = d->pending;
    d->have_pending = 0;
    use_current(d);
}

static void begin_hop(device_t *d, uint32_t now_us) {
    if (d->have_pending) {
        /* At an apex, a command for the hop just flown (or an earlier one: a host that fell behind,
         * a command sent again after a reconnect) came too late for it: its control is the host's
         * latest, for the next hop, whose index keeps counting up (a repeated or backward index
         * would report two hops as one). A hop from rest takes the command as it is. */
        if (d->phase == PHASE_ASCENT && (int16_t)(uint16_t)(d->pending.hop_index - d->current.hop_index) <= 0)
            d->pending.hop_index = (uint16_t)(d->current.hop_index + 1);
        take_pending(d);
    } else {
        d->current.hop_index++; /* no command yet: the last control, until this hop's arrives */
        use_current(d);
    }
    d->have_current = 1;
    d->touchdown_us = MISSING_U32;
    d->liftoff_us = MISSING_U32;
    d->hop_start_us = now_us;
}

static void handle(device_t *d, const frame_t *f) {
    uint8_t buf[PROTO_MAX_PAYLOAD];
    switch (f->kind) {
    case KIND_HELLO: {
        msg_hello_t h;
        if (msg_unpack_hello(f->payload, f->len, &h)) break;
        msg_hello_t me = {PROTO_VERSION, 1, 0, 1, d->p.device_id};
        send_msg(d, KIND_HELLO, buf, msg_pack_hello(&me, buf));
        return;
    }
    case KIND_CONFIGURE: {
        msg_configure_t c;
        if (msg_unpack_configure(f->payload, f->len, &c)) break;
        if (d->armed) {
            ack(d, f->kind, f->seq, STATUS_BUSY);
            return;
        }
        int clamped = clamp_config(d, &c);
        d->config = c;
        ack(d, f->kind, f->seq, clamped ? STATUS_CLAMPED : STATUS_OK);
        return;
    }
    case KIND_ARM:
        if (f->len) break;
        d->fault = 0;
        d->armed = 1;
        ack(d, f->kind, f->seq, STATUS_OK);
        return;
    case KIND_DISARM:
        if (f->len) break;
        make_safe(d);
        ack(d, f->kind, f->seq, STATUS_OK);
        return;
    case KIND_HEARTBEAT: {
        msg_heartbeat_t h;
        if (msg_unpack_heartbeat(f->payload, f->len, &h)) break;
        return;
    }
    case KIND_COMMAND: {
        msg_command_t c;
        if (msg_unpack_command(f->payload, f->len, &c)) break;
        if (!d->armed || d->fault) {
            ack(d, f->kind, f->seq, STATUS_NOT_ARMED);
            return;
        }
        int32_t control = clamp32(c.control, d->config.control_min, d->config.control_max);
        uint8_t status = control != c.control ? STATUS_CLAMPED : STATUS_OK;
        c.control = control;
        d->pending = c;
        d->have_pending = 1;
        ack(d, f->kind, f->seq, status);
        return;
    }
    default: /* a kind the device does not handle (or one it only sends) */
        if (msg_payload_len(f->kind) >= 0 && msg_payload_len(f->kind) != f->len) break;
        ack(d, f->kind, f->seq, STATUS_UNKNOWN_KIND);
        return;
    }
    ack(d, f->kind, f->seq, STATUS_BAD_PAYLOAD);
}

void device_receive(device_t *d, uint8_t byte, uint32_t now_us) {
    frame_t f;
    frame_result_t r = frame_decoder_push(&d->decoder, byte, &f);
    if (r == FRAME_OK) {
        d->last_frame_us = now_us;
        handle(d, &f);
    } else if (r == FRAME_BAD) {
        d->rx_rejected++;
    }
}

static void report_hop(device_t *d, uint32_t now_us, const sensors_t *s) {
    msg_hop_t h;
    h.hop_index = d->current.hop_index;
    h.control = d->current.control;
    h.setpoint_um = d->current.setpoint_um;
    h.measured_apex_um = d->max_body_um == MISSING_I32 ? MISSING_I32
                                                       : d->max_body_um - d->p.body_offset_um - s->stroke_um;
    h.apex_t_us = d->max_body_us;
    h.touchdown_t_us = d->touchdown_us;
    h.liftoff_t_us = d->liftoff_us;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    send_msg(d, KIND_HOP, buf, msg_pack_hop(&h, buf));
    (void)now_us;
}

/* The supply opens at the trigger; a duty of 0 never opens it (the valve stays on exhaust, as the
 * simulator's PWM at duty 0 does, and no "supply open without a lift-off" fault can follow: a
 * robot that does not hop then stalls, fault code 2). */
static void open_supply(device_t *d, uint32_t now_us) {
    d->valve = d->duty_ppm > 0 ? VALVE_SUPPLY : VALVE_EXHAUST;
    d->pressurise_us = now_us;
    d->phase = PHASE_PRESSURISE;
    d->pwm_active = d->valve == VALVE_SUPPLY && d->duty_ppm < 1000000;
    if (d->pwm_active) {
        d->pwm_on_us = (uint32_t)d->duty_ppm / (1000000u / PWM_PERIOD_US);
        if (d->pwm_on_us == 0) d->pwm_on_us = 1;
        d->pwm_on = 1;
        d->pwm_edge_us = now_us;
        d->pwm_next_edge_us = now_us + d->pwm_on_us;
    }
}

/* Moves the PWM past its edges up to now; returns whether one passed. */
static int pwm_update(device_t *d, uint32_t now_us) {
    if (d->valve != VALVE_SUPPLY) d->pwm_active = 0;
    int passed = 0;
    while (d->pwm_active && (int32_t)(now_us - d->pwm_next_edge_us) >= 0) {
        d->pwm_edge_us = d->pwm_next_edge_us;
        d->pwm_on = !d->pwm_on;
        d->pwm_next_edge_us += d->pwm_on ? d->pwm_on_us : PWM_PERIOD_US - d->pwm_on_us;
        passed = 1;
    }
    return passed;
}

static void hop_cycle(device_t *d, uint32_t now_us, const sensors_t *s) {
    int32_t contact = d->p.extended_stroke_um - d->p.contact_margin_um;
    /* An encoder reading outside the stroke (a zero lost in a reset mid-hop, a loose encoder)
     * would keep the lift-off from ever being seen with the supply open. */
    if (s->stroke_um < -d->p.stroke_slack_um || s->stroke_um > d->p.extended_stroke_um + d->p.stroke_slack_um) {
        raise_fault(d, FAULT_SENSOR, now_us, 2);
        return;
    }
    switch (d->phase) {
    case PHASE_DESCENT:
        /* The host answers an apex report with the next hop's command, which a robot cannot wait
         * for at the apex: it arrives during the descent and applies to this hop if it comes
         * before the touchdown (later, or for another hop, it waits for the next apex). */
        if (d->have_pending && d->pending.hop_index == d->current.hop_index) take_pending(d);
        if (s->stroke_um < contact) {
            d->touchdown_us = stamp(now_us);
            d->min_stroke_um = s->stroke_um;
            d->phase = PHASE_STANCE;
        }
        break;
    case PHASE_IDLE: /* standing, armed: the first command starts a hop from the ground */
        if (!(d->armed && d->have_pending)) return;
        begin_hop(d, now_us); /* no touchdown in this hop: it starts on the ground */
        d->min_stroke_um = s->stroke_um;
        d->phase = PHASE_STANCE;
        /* fall through */
    case PHASE_STANCE:
        if (s->stroke_um < d->min_stroke_um) d->min_stroke_um = s->stroke_um;
        /* At the trigger stroke (the command in stroke mode, the fixed pressurisation stroke in
         * duty mode, as the simulator and the virtual device do), or at the bottom of a
         * compression that ends above it (the stroke rising again by the contact margin). */
        if (s->stroke_um <= (d->config.control_variable == 1 ? d->p.pressurise_stroke_um : d->current.control) ||
            s->stroke_um > d->min_stroke_um + d->p.contact_margin_um)
            open_supply(d, now_us);
        break;
    case PHASE_PRESSURISE:
        if (d->valve == VALVE_SUPPLY && now_us - d->pressurise_us > d->p.max_pressurise_us) {
            raise_fault(d, FAULT_SENSOR, now_us, 1); /* no lift-off: the supply must not stay open */
            return;
        }
        if (s->stroke_um >= contact) {
            d->valve = VALVE_EXHAUST;
            d->liftoff_us = stamp(now_us);
            d->max_body_um = MISSING_I32;
            d->phase = PHASE_ASCENT;
        }
        break;
    case PHASE_ASCENT:
        if (s->body_height_um != MISSING_I32) {
            if (d->max_body_um == MISSING_I32 || s->body_height_um > d->max_body_um) {
                d->max_body_um = s->body_height_um;
                d->max_body_us = stamp(now_us);
            } else if (s->body_height_um < d->max_body_um - d->p.apex_margin_um) {
                report_hop(d, now_us, s);
                begin_hop(d, now_us);
                d->phase = PHASE_DESCENT;
            }
        }
        break;
    }
    if (now_us - d->hop_start_us > d->p.hop_timeout_us) raise_fault(d, FAULT_STALLED, now_us, 0);
}

uint8_t device_output_valve(const device_t *d) {
    return d->valve == VALVE_SUPPLY && d->pwm_active && !d->pwm_on ? VALVE_EXHAUST : d->valve;
}

static void send_telemetry(device_t *d, uint32_t t_us, int32_t stroke_um, int32_t body_um, uint8_t output,
                           int ground) {
    msg_telemetry_t t;
    t.t_us = stamp(t_us);
    t.stroke_um = stroke_um;
    t.body_height_um = body_um;
    t.valve = output;
    t.flags = (uint8_t)((d->armed ? FLAG_ARMED : 0) | (d->fault ? FLAG_FAULT : 0) |
                        (ground ? FLAG_GROUND : 0) |
                        (d->phase != PHASE_IDLE ? FLAG_IN_HOP : 0));
    t.hop_index = d->current.hop_index;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    send_msg(d, KIND_TELEMETRY, buf, msg_pack_telemetry(&t, buf));
}

void device_tick(device_t *d, uint32_t now_us, const sensors_t *s) {
    uint32_t silent_us = now_us - d->last_frame_us;
    if (d->armed && silent_us > (uint32_t)d->config.watchdog_ms * 1000u) {
        uint32_t ms = silent_us / 1000u;
        raise_fault(d, FAULT_WATCHDOG, now_us, (uint16_t)(ms > 65535u ? 65535u : ms));
    }
    uint8_t valve_before = d->valve;
    if (d->armed) hop_cycle(d, now_us, s);
    int edge = pwm_update(d, now_us) && d->valve == valve_before;
    /* Off, the schedule follows the clock, so that turning it on again sends at once (a schedule
     * left behind for more than 2^31 us would look like the future to the signed comparison). */
    if (!d->config.telemetry_rate_hz) d->next_telemetry_us = now_us;
    if (!d->config.telemetry_rate_hz) return;
    int due = (int32_t)(now_us - d->next_telemetry_us) >= 0;
    if (due) {
        uint32_t period_us = 1000000u / d->config.telemetry_rate_hz;
        d->next_telemetry_us += period_us;
        /* Fell behind (a stalled tick): this late sample counts as the due one, and the schedule
         * resumes a period after it (not at the next tick, which would send two samples 1 ms
         * apart). */
        if ((int32_t)(now_us - d->next_telemetry_us) >= 0) d->next_telemetry_us = now_us + period_us;
    }
    /* Also when the output changes, off the schedule (which it leaves as it is), so that the
     * host's log shows each change at its time: a command at its tick, with the tick's readings;
     * a PWM edge, which falls between ticks, at the edge's own time, with its readings MISSING
     * (the sensors are read at the ticks). */
    uint8_t output = device_output_valve(d);
    if (output == d->sent_valve && !due) return;
    int ground = s->stroke_um < d->p.extended_stroke_um - d->p.contact_margin_um;
    if (output != d->sent_valve && edge && d->pwm_edge_us != now_us) {
        send_telemetry(d, d->pwm_edge_us, MISSING_I32, MISSING_I32, output, ground);
        d->sent_valve = output;
        if (!due) return;
    }
    d->sent_valve = output;
    send_telemetry(d, now_us, s->stroke_um, s->body_height_um, output, ground);
}

int32_t device_supply_duty_ppm(const device_t *d) { return d->valve == VALVE_SUPPLY ? d->duty_ppm : 0; }

void ir_filter_init(ir_filter_t *f) {
    memset(f, 0, sizeof *f);
    f->filtered_um = MISSING_I32;
}

static int32_t median3(const int32_t v[3]) {
    int32_t lo = v[0] < v[1] ? v[0] : v[1], hi = v[0] < v[1] ? v[1] : v[0];
    return v[2] < lo ? lo : (v[2] > hi ? hi : v[2]);
}

int32_t ir_filter_update(ir_filter_t *f, const ir_curve_t *c, int16_t adc) {
    int32_t h = adc > c->adc0 ? c->k / (adc - c->adc0) + c->bias_um : MISSING_I32;
    if (h == MISSING_I32 || (c->max_um > 0 && h > c->max_um)) {
        if (f->bad_in_a_row < IR_STALE_READINGS) f->bad_in_a_row++;
        if (f->bad_in_a_row >= IR_STALE_READINGS) {
            f->filtered_um = MISSING_I32;
            f->raw_count = 0;
        }
        return f->filtered_um;
    }
    f->bad_in_a_row = 0;
    f->raw_um[0] = f->raw_um[1];
    f->raw_um[1] = f->raw_um[2];
    f->raw_um[2] = h;
    if (f->raw_count < 3) f->raw_count++;
    int32_t m = f->raw_count < 3 ? h : median3(f->raw_um);
    f->filtered_um = f->filtered_um == MISSING_I32 ? m : f->filtered_um + (m - f->filtered_um) / 6;
    return f->filtered_um;
}
