/* Host unit tests of the firmware's protocol code and device state machine: the test vectors of
 * docs/protocol.md (path in argv[1]), rejection of bad input, and the device semantics. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../src/device.h"

static int failures;
#define CHECK(cond)                                                                \
    do {                                                                           \
        if (!(cond)) {                                                             \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
            failures++;                                                            \
        }                                                                          \
    } while (0)

static size_t unhex(const char *s, size_t n, uint8_t *out) {
    size_t len = 0;
    for (size_t i = 0; i + 1 < n; i += 2) {
        unsigned v;
        sscanf(s + i, "%2x", &v);
        out[len++] = (uint8_t)v;
    }
    return len;
}

/* A table cell between backticks, or "(empty)"; returns its byte length. */
static size_t cell_bytes(const char *cell, uint8_t *out) {
    const char *a = strchr(cell, '`');
    if (!a) return 0;
    const char *b = strchr(a + 1, '`');
    return unhex(a + 1, (size_t)(b - a - 1), out);
}

/* Re-packs a payload through the typed unpack/pack of its kind. */
static int repack(uint8_t kind, const uint8_t *p, size_t len, uint8_t *out, size_t *n) {
    union {
        msg_hello_t hello; msg_configure_t configure; msg_heartbeat_t heartbeat; msg_command_t command;
        msg_telemetry_t telemetry; msg_hop_t hop; msg_fault_t fault; msg_ack_t ack;
    } m;
    switch (kind) {
    case KIND_HELLO: if (msg_unpack_hello(p, len, &m.hello)) return -1; *n = msg_pack_hello(&m.hello, out); return 0;
    case KIND_CONFIGURE:
        if (msg_unpack_configure(p, len, &m.configure)) return -1;
        *n = msg_pack_configure(&m.configure, out); return 0;
    case KIND_ARM: case KIND_DISARM: *n = 0; return len ? -1 : 0;
    case KIND_HEARTBEAT:
        if (msg_unpack_heartbeat(p, len, &m.heartbeat)) return -1;
        *n = msg_pack_heartbeat(&m.heartbeat, out); return 0;
    case KIND_COMMAND:
        if (msg_unpack_command(p, len, &m.command)) return -1;
        *n = msg_pack_command(&m.command, out); return 0;
    case KIND_TELEMETRY:
        if (msg_unpack_telemetry(p, len, &m.telemetry)) return -1;
        *n = msg_pack_telemetry(&m.telemetry, out); return 0;
    case KIND_HOP: if (msg_unpack_hop(p, len, &m.hop)) return -1; *n = msg_pack_hop(&m.hop, out); return 0;
    case KIND_FAULT: if (msg_unpack_fault(p, len, &m.fault)) return -1; *n = msg_pack_fault(&m.fault, out); return 0;
    case KIND_ACK: if (msg_unpack_ack(p, len, &m.ack)) return -1; *n = msg_pack_ack(&m.ack, out); return 0;
    default: return -1;
    }
}

static void check_vectors(const char *path) {
    FILE *f = fopen(path, "r");
    if (!f) {
        perror(path);
        exit(2);
    }
    char line[1024];
    int framing = 0, messages = 0, in_messages = 0, in_framing = 0;
    while (fgets(line, sizeof line, f)) {
        if (strncmp(line, "## ", 3) == 0) {
            in_messages = strstr(line, "Message test vectors") != NULL;
            in_framing = strstr(line, "Framing test vectors") != NULL;
        }
        if (!(in_messages || in_framing) || line[0] != '|' || !strchr(line, '`')) continue;
        /* Cells: [name |] kind | seq | payload | frame |. */
        char *cells[8];
        int n = 0;
        for (char *c = strtok(line + 1, "|"); c && n < 8; c = strtok(NULL, "|")) cells[n++] = c;
        int k = in_messages ? 1 : 0;
        if (n < k + 4) continue;
        uint8_t kind = (uint8_t)strtoul(cells[k], NULL, 16);
        uint16_t seq = (uint16_t)strtoul(cells[k + 1], NULL, 0);
        uint8_t payload[128], frame[256], out[PROTO_MAX_FRAME];
        size_t plen = strstr(cells[k + 2], "(empty)") ? 0 : cell_bytes(cells[k + 2], payload);
        size_t flen = cell_bytes(cells[k + 3], frame);
        size_t m = frame_encode(kind, seq, payload, plen, out);
        CHECK(m == flen && memcmp(out, frame, m) == 0);
        frame_decoder_t d;
        frame_decoder_init(&d);
        frame_t got;
        frame_result_t r = FRAME_NONE;
        for (size_t i = 0; i < flen; i++) r = frame_decoder_push(&d, frame[i], &got);
        CHECK(r == FRAME_OK && got.kind == kind && got.seq == seq && got.len == plen);
        CHECK(memcmp(got.payload, payload, plen) == 0);
        if (in_messages) {
            uint8_t again[PROTO_MAX_PAYLOAD];
            size_t alen = 99;
            CHECK(msg_payload_len(kind) == (int)plen);
            CHECK(repack(kind, payload, plen, again, &alen) == 0 && alen == plen);
            CHECK(memcmp(again, payload, plen) == 0);
            messages++;
        } else {
            framing++;
        }
    }
    fclose(f);
    CHECK(framing == 4);
    CHECK(messages == 10);
    printf("vectors: %d framing, %d message\n", framing, messages);
}

static void check_rejection(void) {
    uint8_t crc_input[] = "123456789";
    CHECK(crc16_ccitt_false(crc_input, 9) == 0x29B1);
    uint8_t out[PROTO_MAX_FRAME], in[4] = {0x11, 0x22, 0x00, 0x33};
    CHECK(cobs_encode(in, 4, out, sizeof out) == 5 && out[0] == 3 && out[3] == 2);
    uint8_t bad_cobs[] = {0x05, 0x11};
    CHECK(cobs_decode(bad_cobs, 2, out, sizeof out) == -1);
    uint8_t payload[3] = {1, 2, 3};
    size_t n = frame_encode(KIND_COMMAND, 7, payload, 3, out);
    frame_decoder_t d;
    frame_decoder_init(&d);
    frame_t f;
    uint8_t garbled[PROTO_MAX_FRAME];
    memcpy(garbled, out, n);
    garbled[2] ^= 0x40;
    for (size_t i = 0; i < n; i++) frame_decoder_push(&d, garbled[i], &f);
    for (size_t i = 0; i + 3 < n; i++) frame_decoder_push(&d, out[i], &f);
    frame_decoder_push(&d, 0, &f); /* truncated */
    srand(1);
    for (int i = 0; i < 100000; i++) frame_decoder_push(&d, (uint8_t)(rand() % 37 ? rand() : 0), &f);
    frame_decoder_push(&d, 0, &f);
    frame_result_t r = FRAME_NONE;
    for (size_t i = 0; i < n; i++) r = frame_decoder_push(&d, out[i], &f);
    CHECK(r == FRAME_OK && f.seq == 7 && f.len == 3);
    CHECK(d.bad >= 2);
    uint8_t t[16] = {0};
    msg_telemetry_t tm;
    t[12] = 3;
    CHECK(msg_unpack_telemetry(t, 16, &tm) == -1);
    CHECK(msg_unpack_telemetry(t, 15, &tm) == -1);
    CHECK(msg_payload_len(0x20) == -1);
    /* A fault code (1-4) or an ack status (0-5) that v1 does not define. */
    uint8_t fault_payload[8] = {0, 2, 0, 0, 0, 0, 0, 0};
    msg_fault_t fm;
    CHECK(msg_unpack_fault(fault_payload, 8, &fm) == -1);
    fault_payload[0] = 5;
    CHECK(msg_unpack_fault(fault_payload, 8, &fm) == -1);
    fault_payload[0] = FAULT_OVERRUN;
    CHECK(msg_unpack_fault(fault_payload, 8, &fm) == 0);
    uint8_t ack_payload[4] = {KIND_COMMAND, 6, 0, 0};
    msg_ack_t am;
    CHECK(msg_unpack_ack(ack_payload, 4, &am) == -1);
    ack_payload[1] = STATUS_UNKNOWN_KIND;
    CHECK(msg_unpack_ack(ack_payload, 4, &am) == 0);
}

/* The device under test: its output frames are decoded into a log. */
typedef struct {
    frame_decoder_t dec;
    frame_t frames[256];
    int n, telemetry;
    msg_telemetry_t last_telemetry;
    msg_telemetry_t samples[512]; /* the first 512 telemetry samples */
} capture_t;

/* Keeps every frame but telemetry, which is counted (the last one kept). */
static void capture(void *ctx, const uint8_t *bytes, size_t len) {
    capture_t *c = ctx;
    for (size_t i = 0; i < len; i++) {
        frame_t f;
        if (frame_decoder_push(&c->dec, bytes[i], &f) != FRAME_OK) continue;
        if (f.kind == KIND_TELEMETRY) {
            msg_unpack_telemetry(f.payload, f.len, &c->last_telemetry);
            if (c->telemetry < 512) c->samples[c->telemetry] = c->last_telemetry;
            c->telemetry++;
        } else if (c->n < 256) {
            c->frames[c->n++] = f;
        }
    }
}

static const frame_t *last_of(const capture_t *c, uint8_t kind) {
    for (int i = c->n - 1; i >= 0; i--)
        if (c->frames[i].kind == kind) return &c->frames[i];
    return NULL;
}

static void host_send(device_t *dev, uint8_t kind, uint16_t seq, const uint8_t *p, size_t len, uint32_t t) {
    uint8_t frame[PROTO_MAX_FRAME];
    size_t n = frame_encode(kind, seq, p, len, frame);
    for (size_t i = 0; i < n; i++) device_receive(dev, frame[i], t);
}

static uint8_t ack_status(const capture_t *c, uint16_t seq) {
    for (int i = c->n - 1; i >= 0; i--) {
        msg_ack_t a;
        if (c->frames[i].kind == KIND_ACK && msg_unpack_ack(c->frames[i].payload, c->frames[i].len, &a) == 0 &&
            a.acked_seq == seq)
            return a.status;
    }
    return 0xFF;
}

static void check_device(void) {
    static const device_params_t p = {
        .stroke_min_um = 120000, .stroke_max_um = 145000, .duty_min_ppm = 0, .duty_max_ppm = 1000000,
        .extended_stroke_um = 150000, .contact_margin_um = 2000, .apex_margin_um = 3000,
        .body_offset_um = 350000, .stroke_duty_ppm = 1000000, .hop_timeout_us = 5000000,
        .max_telemetry_hz = 384, .device_id = 7,
    };
    capture_t c;
    memset(&c, 0, sizeof c);
    device_t dev;
    device_init(&dev, &p, capture, &c, 0);
    CHECK(dev.valve == VALVE_EXHAUST && !dev.armed);    /* boot to exhaust */
    CHECK(dev.config.telemetry_rate_hz == 384);           /* the line's limit */
    uint8_t buf[PROTO_MAX_PAYLOAD];
    msg_command_t cmd = {0, 200000, 200000};
    host_send(&dev, KIND_COMMAND, 1, buf, msg_pack_command(&cmd, buf), 1000);
    CHECK(ack_status(&c, 1) == STATUS_NOT_ARMED);
    msg_configure_t cfg = {5000, 10, 0, 0, 1000000};
    host_send(&dev, KIND_CONFIGURE, 2, buf, msg_pack_configure(&cfg, buf), 2000);
    CHECK(ack_status(&c, 2) == STATUS_CLAMPED);
    CHECK(dev.config.telemetry_rate_hz == 384 && dev.config.watchdog_ms == 50);
    CHECK(dev.config.control_min == 120000 && dev.config.control_max == 145000);
    cfg.watchdog_ms = 200;
    host_send(&dev, KIND_CONFIGURE, 3, buf, msg_pack_configure(&cfg, buf), 3000);
    host_send(&dev, KIND_ARM, 4, buf, 0, 4000);
    CHECK(dev.armed && ack_status(&c, 4) == STATUS_OK);
    host_send(&dev, KIND_CONFIGURE, 5, buf, msg_pack_configure(&cfg, buf), 5000);
    CHECK(ack_status(&c, 5) == STATUS_BUSY);
    host_send(&dev, KIND_COMMAND, 6, buf, msg_pack_command(&cmd, buf), 6000);
    CHECK(ack_status(&c, 6) == STATUS_CLAMPED && dev.pending.control == 145000);
    /* A hop from rest: supply at once (stroke below the command), exhaust at lift-off, apex. */
    uint32_t t = 7000;
    sensors_t s = {0, 348000};
    device_tick(&dev, t, &s);
    CHECK(dev.valve == VALVE_SUPPLY && device_supply_duty_ppm(&dev) == 1000000);
    msg_heartbeat_t hb = {0};
    for (int32_t stroke = 0; stroke <= 150000; stroke += 5000) {
        t += 2000;
        s.stroke_um = stroke;
        host_send(&dev, KIND_HEARTBEAT, 7, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
    }
    CHECK(dev.valve == VALVE_EXHAUST && dev.phase == PHASE_ASCENT);
    for (int i = 0; i < 200 && !last_of(&c, KIND_HOP); i++) {
        t += 2000;
        s.body_height_um = 500000 + 100000 - (i - 50) * (i - 50) * 40; /* up, then down */
        host_send(&dev, KIND_HEARTBEAT, 8, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
    }
    const frame_t *hf = last_of(&c, KIND_HOP);
    msg_hop_t hop;
    CHECK(hf && msg_unpack_hop(hf->payload, hf->len, &hop) == 0);
    CHECK(hop.control == 145000 && hop.setpoint_um == 200000);
    CHECK(hop.measured_apex_um == 600000 - 350000 - 150000);
    CHECK(dev.phase == PHASE_DESCENT);
    /* The next hop began with the last control; its own command, sent in answer to the report,
     * arrives in the descent and applies to it: the supply opens at 125 mm, not 145 mm. */
    CHECK(dev.current.hop_index == 1 && dev.current.control == 145000);
    msg_command_t next = {1, 125000, 200000};
    t += 2000;
    host_send(&dev, KIND_COMMAND, 16, buf, msg_pack_command(&next, buf), t);
    CHECK(ack_status(&c, 16) == STATUS_OK);
    device_tick(&dev, t, &s);
    CHECK(dev.current.control == 125000 && !dev.have_pending);
    int32_t opened_at = -1;
    for (int32_t stroke = 150000; stroke >= 100000 && opened_at < 0; stroke -= 1000) {
        t += 1000;
        s.stroke_um = stroke;
        device_tick(&dev, t, &s);
        if (dev.valve == VALVE_SUPPLY) opened_at = stroke;
        /* A command after the touchdown waits for the next hop. */
        if (stroke == 140000) {
            msg_command_t late = {2, 130000, 200000};
            host_send(&dev, KIND_COMMAND, 17, buf, msg_pack_command(&late, buf), t);
        }
    }
    CHECK(opened_at == 125000);
    CHECK(dev.current.control == 125000 && dev.have_pending && dev.pending.hop_index == 2);
    /* A command re-sent for hop 1 after its touchdown (the host late, or re-sending after a
     * reconnect) replaces the pending one; at the apex its control goes to the next hop, which
     * is hop 2, not a second hop 1. */
    msg_command_t again = {1, 135000, 200000};
    host_send(&dev, KIND_COMMAND, 18, buf, msg_pack_command(&again, buf), t);
    for (int32_t stroke = 100000; stroke <= 150000; stroke += 5000) {
        t += 1000;
        s.stroke_um = stroke;
        host_send(&dev, KIND_HEARTBEAT, 19, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
    }
    CHECK(dev.phase == PHASE_ASCENT);
    for (int i = 0; i < 200 && dev.phase == PHASE_ASCENT; i++) {
        t += 2000;
        s.body_height_um = 500000 + 100000 - (i - 50) * (i - 50) * 40;
        host_send(&dev, KIND_HEARTBEAT, 20, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
    }
    CHECK(dev.phase == PHASE_DESCENT && dev.current.hop_index == 2 && dev.current.control == 135000);
    /* The host goes silent: after the watchdog time the valve exhausts and the fault latches. */
    uint32_t silent_from = t;
    while (dev.armed) {
        t += 1000;
        device_tick(&dev, t, &s);
    }
    const frame_t *ff = last_of(&c, KIND_FAULT);
    msg_fault_t fault;
    CHECK(ff && msg_unpack_fault(ff->payload, ff->len, &fault) == 0);
    CHECK(fault.code == FAULT_WATCHDOG && fault.valve == VALVE_EXHAUST);
    CHECK(t - silent_from <= 201000u && fault.detail >= 200 && fault.detail <= 201);
    CHECK(dev.valve == VALVE_EXHAUST && dev.fault == FAULT_WATCHDOG);
    host_send(&dev, KIND_COMMAND, 9, buf, msg_pack_command(&cmd, buf), t);
    CHECK(ack_status(&c, 9) == STATUS_NOT_ARMED);
    host_send(&dev, KIND_ARM, 10, buf, 0, t);
    CHECK(dev.armed && dev.fault == 0);
    host_send(&dev, KIND_DISARM, 11, buf, 0, t);
    CHECK(!dev.armed && dev.valve == VALVE_EXHAUST && ack_status(&c, 11) == STATUS_OK);
    host_send(&dev, 0x20, 12, buf, 0, t);
    CHECK(ack_status(&c, 12) == STATUS_UNKNOWN_KIND);
    host_send(&dev, KIND_ACK, 13, buf, 3, t);
    CHECK(ack_status(&c, 13) == STATUS_BAD_PAYLOAD);
    /* Telemetry at the configured rate. */
    host_send(&dev, KIND_ARM, 14, buf, 0, t);
    c.telemetry = 0;
    for (int i = 0; i < 1000; i++) {
        t += 1000;
        if (i % 50 == 0) host_send(&dev, KIND_HEARTBEAT, 15, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
    }
    CHECK(c.telemetry >= 383 && c.telemetry <= 385);
    CHECK(c.last_telemetry.flags & FLAG_ARMED && c.last_telemetry.valve == VALVE_EXHAUST);
}

/* An armed device with a pending stroke command, at time t. */
static void armed_with_command(device_t *dev, capture_t *c, int32_t control, uint32_t t) {
    static const device_params_t p = {
        .stroke_min_um = 120000, .stroke_max_um = 145000, .duty_min_ppm = 0, .duty_max_ppm = 1000000,
        .extended_stroke_um = 150000, .contact_margin_um = 2000, .apex_margin_um = 3000,
        .body_offset_um = 350000, .stroke_duty_ppm = 1000000, .hop_timeout_us = 5000000,
        .max_telemetry_hz = 384, .device_id = 7,
    };
    memset(c, 0, sizeof *c);
    device_init(dev, &p, capture, c, t);
    uint8_t buf[PROTO_MAX_PAYLOAD];
    host_send(dev, KIND_ARM, 1, buf, 0, t);
    msg_command_t cmd = {0, control, 200000};
    host_send(dev, KIND_COMMAND, 2, buf, msg_pack_command(&cmd, buf), t);
}

/* An armed device configured as `cfg` (telemetry rate, control variable, limits) with a
 * pending command of `control`, at t = 1000 us. */
static void configured_with_command(device_t *dev, capture_t *c, const msg_configure_t *cfg, int32_t control) {
    armed_with_command(dev, c, 130000, 1000);
    uint8_t buf[PROTO_MAX_PAYLOAD];
    host_send(dev, KIND_DISARM, 40, buf, 0, 1000);
    host_send(dev, KIND_CONFIGURE, 41, buf, msg_pack_configure(cfg, buf), 1000);
    host_send(dev, KIND_ARM, 42, buf, 0, 1000);
    msg_command_t cmd = {0, control, 200000};
    host_send(dev, KIND_COMMAND, 43, buf, msg_pack_command(&cmd, buf), 1000);
    c->telemetry = 0;
}

static uint8_t last_fault(const capture_t *c, uint16_t *detail) {
    const frame_t *f = last_of(c, KIND_FAULT);
    msg_fault_t fault;
    if (!f || msg_unpack_fault(f->payload, f->len, &fault) != 0) return 0;
    *detail = fault.detail;
    return fault.code;
}

static void check_safety(void) {
    capture_t c;
    device_t dev;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    msg_heartbeat_t hb = {0};
    uint16_t detail = 0;
    /* A lift-off that never comes (the encoder zero lost in a reset mid-hop): the supply closes
     * after max_pressurise_us, not after the 5 s hop timeout. */
    armed_with_command(&dev, &c, 130000, 1000);
    sensors_t s = {0, 348000};
    uint32_t t = 1000, opened = 0;
    for (int i = 0; i < 1000 && dev.armed; i++) {
        t += 1000;
        if (i % 20 == 0) host_send(&dev, KIND_HEARTBEAT, 3, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
        if (dev.valve == VALVE_SUPPLY && !opened) opened = t;
    }
    CHECK(opened && !dev.armed && dev.valve == VALVE_EXHAUST);
    CHECK(last_fault(&c, &detail) == FAULT_SENSOR && detail == 1);
    CHECK(t - opened <= 302000u);
    /* A stroke outside the cylinder: a sensor fault at once. */
    armed_with_command(&dev, &c, 130000, 1000);
    s.stroke_um = 160000;
    device_tick(&dev, 2000, &s);
    CHECK(!dev.armed && dev.valve == VALVE_EXHAUST && last_fault(&c, &detail) == FAULT_SENSOR && detail == 2);
    /* The first hop starts on the ground: its report says no touchdown was seen. */
    armed_with_command(&dev, &c, 145000, 1000);
    s.stroke_um = 0;
    t = 1000;
    for (int32_t stroke = 0; stroke <= 150000; stroke += 5000) {
        t += 2000;
        s.stroke_um = stroke;
        device_tick(&dev, t, &s);
    }
    CHECK(dev.touchdown_us == MISSING_U32 && dev.phase == PHASE_ASCENT);
    /* A shallow compression that never reaches the commanded stroke: the supply opens at its
     * bottom, once the stroke has risen by the contact margin. */
    dev.phase = PHASE_DESCENT;
    dev.current.control = 120000;
    int32_t strokes[] = {150000, 146000, 140000, 134000, 131000, 130500, 131500, 132600, 134000};
    int opened_at = -1;
    for (int i = 0; i < (int)(sizeof strokes / sizeof *strokes); i++) {
        t += 2000;
        s.stroke_um = strokes[i];
        host_send(&dev, KIND_HEARTBEAT, 4, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
        if (opened_at < 0 && dev.valve == VALVE_SUPPLY) opened_at = i;
    }
    CHECK(opened_at == 7); /* 132.6 mm > 130.5 mm + 2 mm */
    /* Duty mode: the supply opens at the fixed pressurisation stroke (the stroke minimum here),
     * with the commanded duty, not at touchdown. */
    armed_with_command(&dev, &c, 130000, 1000);
    host_send(&dev, KIND_DISARM, 8, buf, 0, 1000);
    msg_configure_t duty = {100, 200, 1, 0, 1000000};
    host_send(&dev, KIND_CONFIGURE, 9, buf, msg_pack_configure(&duty, buf), 1000);
    host_send(&dev, KIND_ARM, 10, buf, 0, 1000);
    msg_command_t half = {0, 500000, 200000};
    host_send(&dev, KIND_COMMAND, 11, buf, msg_pack_command(&half, buf), 1000);
    s.stroke_um = 150000;
    device_tick(&dev, 2000, &s); /* from rest at full stroke: the hop starts, no supply yet */
    CHECK(dev.phase == PHASE_STANCE && dev.valve == VALVE_EXHAUST);
    s.stroke_um = 125000;
    device_tick(&dev, 4000, &s);
    CHECK(dev.valve == VALVE_EXHAUST);
    s.stroke_um = 119000;
    device_tick(&dev, 6000, &s);
    CHECK(dev.valve == VALVE_SUPPLY && device_supply_duty_ppm(&dev) == 500000);
    /* Telemetry switched off for longer than 2^31 us, then on again: it resumes at once. */
    armed_with_command(&dev, &c, 130000, 1000);
    host_send(&dev, KIND_DISARM, 5, buf, 0, 1000);
    msg_configure_t off = {0, 200, 0, 120000, 145000};
    host_send(&dev, KIND_CONFIGURE, 6, buf, msg_pack_configure(&off, buf), 1000);
    CHECK(dev.config.telemetry_rate_hz == 0);
    t = 1000;
    for (int i = 0; i < 100; i++) {
        t += 30000000u; /* 50 minutes in 30 s ticks */
        device_tick(&dev, t, &s);
    }
    msg_configure_t on = {100, 200, 0, 120000, 145000};
    host_send(&dev, KIND_CONFIGURE, 7, buf, msg_pack_configure(&on, buf), t);
    c.telemetry = 0;
    for (int i = 0; i < 100; i++) {
        t += 1000;
        device_tick(&dev, t, &s);
    }
    CHECK(c.telemetry >= 9 && c.telemetry <= 11);
}

/* Frames that fail their CRC do not feed the watchdog: a host (or a noisy line) sending only
 * garbage for longer than the watchdog time leaves the valve exhausted and the fault latched. */
static void check_garbage_does_not_feed_the_watchdog(void) {
    capture_t c;
    device_t dev;
    armed_with_command(&dev, &c, 130000, 1000);
    sensors_t s = {150000, 500000}; /* hanging in the air: no hop begins */
    uint8_t frame[PROTO_MAX_FRAME], buf[PROTO_MAX_PAYLOAD];
    msg_heartbeat_t hb = {0};
    size_t n = frame_encode(KIND_HEARTBEAT, 3, buf, msg_pack_heartbeat(&hb, buf), frame);
    frame[1] ^= 0x10; /* a bit flipped in the body: the CRC no longer matches */
    uint32_t t = 1000, rejected = dev.rx_rejected;
    for (int i = 0; i < 300 && dev.armed; i++) {
        t += 1000;
        if (i % 10 == 0)
            for (size_t k = 0; k < n; k++) device_receive(&dev, frame[k], t);
        device_tick(&dev, t, &s);
    }
    CHECK(dev.rx_rejected > rejected);
    CHECK(!dev.armed && dev.fault == FAULT_WATCHDOG && dev.valve == VALVE_EXHAUST);
    CHECK(t - 1000 >= 200000u && t - 1000 <= 202000u); /* the default 200 ms from the last good frame */
}

/* The IR path: the curve, the low-pass, out-of-range readings held briefly, then MISSING. */
static void check_ir_filter(void) {
    ir_curve_t c = {60000000, 0, 20, 1500000};
    ir_filter_t f;
    ir_filter_init(&f);
    CHECK(ir_filter_update(&f, &c, 5) == MISSING_I32); /* no good reading yet */
    CHECK(ir_filter_update(&f, &c, 320) == 200000);    /* 6e7 / 300: the first reading as is */
    CHECK(ir_filter_update(&f, &c, 420) == 200000 + (150000 - 200000) / 6);
    int32_t held = f.filtered_um;
    for (unsigned i = 1; i < IR_STALE_READINGS; i++) CHECK(ir_filter_update(&f, &c, 0) == held);
    CHECK(ir_filter_update(&f, &c, 0) == MISSING_I32); /* the 20th bad reading in a row */
    CHECK(ir_filter_update(&f, &c, 10) == MISSING_I32);
    CHECK(ir_filter_update(&f, &c, 620) == 100000); /* restarts from the next good reading */
    for (unsigned i = 1; i < IR_STALE_READINGS; i++) ir_filter_update(&f, &c, 0);
    CHECK(ir_filter_update(&f, &c, 320) == 100000 + (200000 - 100000) / 6); /* 19 bad ones: no reset */
    /* A glitch: just above adc0 the curve gives metres. Beyond the sensor's range it is a bad
     * reading; inside it, the median of three drops a single one (it would make a false apex). */
    ir_filter_init(&f);
    for (int i = 0; i < 10; i++) ir_filter_update(&f, &c, 120); /* 0.6 m */
    CHECK(f.filtered_um == 600000);
    CHECK(ir_filter_update(&f, &c, 21) == 600000);  /* 60 m: out of range */
    CHECK(ir_filter_update(&f, &c, 60) == 600000);  /* 1.5 m once: the median is 0.6 m */
    CHECK(ir_filter_update(&f, &c, 120) == 600000 && ir_filter_update(&f, &c, 120) == 600000);
    /* Two in a row are a change of height, not a glitch: the second passes. */
    CHECK(ir_filter_update(&f, &c, 60) == 600000 && ir_filter_update(&f, &c, 60) == 600000 + 900000 / 6);
}

/* A sample at the tick of each valve command, off the telemetry schedule: the host's log shows
 * the supply at its trigger and the exhaust at the lift-off, to the 1 ms tick, not at the next
 * sample 10 ms later; the schedule itself is not moved. */
static void check_command_samples(void) {
    device_t dev;
    capture_t c;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    msg_configure_t cfg = {100, 200, 0, 120000, 145000}; /* 100 Hz, stroke mode, its limits */
    configured_with_command(&dev, &c, &cfg, 130000);
    CHECK(dev.config.telemetry_rate_hz == 100 && dev.have_pending);
    sensors_t s = {150000, 500000};
    msg_heartbeat_t hb = {0};
    uint32_t t = 1000;
    int changes = 0, on_schedule = 0;
    uint8_t before = dev.valve;
    for (int i = 0; i < 400; i++) {
        t += 1000;
        s.stroke_um = i < 20 ? 150000 - 2000 * i : 110000 + 2000 * (i - 20); /* down, then up */
        if (s.stroke_um > 150000) s.stroke_um = 150000;
        if (i % 50 == 0) host_send(&dev, KIND_HEARTBEAT, 44, buf, msg_pack_heartbeat(&hb, buf), t);
        int sent = c.telemetry;
        int due = (int32_t)(t - dev.next_telemetry_us) >= 0;
        uint32_t next = dev.next_telemetry_us;
        device_tick(&dev, t, &s);
        on_schedule += due;
        /* the schedule moves on by one period on its own ticks only */
        CHECK(dev.next_telemetry_us == (due ? next + 10000u : next));
        if (dev.valve != before) {
            changes++;
            CHECK(c.telemetry == sent + 1 && c.last_telemetry.t_us == t && c.last_telemetry.valve == dev.valve);
            before = dev.valve;
        } else {
            CHECK(c.telemetry == sent + due);
        }
    }
    CHECK(changes == 2 && on_schedule >= 39 && on_schedule <= 41);
}

/* Duty mode at 0.5125: telemetry reports the output, exhaust in the PWM's off phase, and sends a
 * sample at each PWM edge: an on-edge falls on a tick (every 20 ms from the supply's opening) and
 * shows in its sample; an off-edge 10.25 ms after it falls between ticks and is sent at its own
 * time with its readings MISSING. Timer1's phase is followed by its edges, not by division. */
static void check_pwm_samples(void) {
    device_t dev;
    capture_t c;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    /* Duty mode at 10 Hz: the schedule's samples 100 ms apart, so the edges' stand out. */
    msg_configure_t cfg = {10, 200, 1, 0, 1000000};
    configured_with_command(&dev, &c, &cfg, 512500);
    sensors_t s = {110000, 460000}; /* standing below the pressurisation stroke: opens at once */
    msg_heartbeat_t hb = {0};
    uint32_t t = 2000;
    device_tick(&dev, t, &s);
    const uint32_t opened = t;
    CHECK(dev.valve == VALVE_SUPPLY && device_supply_duty_ppm(&dev) == 512500);
    CHECK(c.telemetry == 1 && c.samples[0].t_us == t && c.samples[0].valve == VALVE_SUPPLY);
    for (int i = 1; i <= 70; i++) {
        t += 1000;
        if (i % 40 == 0) host_send(&dev, KIND_HEARTBEAT, 54, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
        uint32_t phase = (t - opened) % 20000u;
        CHECK(device_output_valve(&dev) == (phase < 10250u ? VALVE_SUPPLY : VALVE_EXHAUST));
    }
    /* The samples: every edge once, at its time, in time order; the schedule's in between. */
    int on_edges = 0, off_edges = 0;
    for (int k = 1; k < c.telemetry; k++) {
        const msg_telemetry_t *m = &c.samples[k];
        CHECK(m->t_us > c.samples[k - 1].t_us);
        uint32_t phase = (m->t_us - opened) % 20000u;
        if (m->valve != c.samples[k - 1].valve) {
            if (m->valve == VALVE_SUPPLY) {
                on_edges++;
                CHECK(phase == 0 && m->stroke_um == 110000);
            } else {
                off_edges++;
                CHECK(phase == 10250u && m->stroke_um == MISSING_I32 && m->body_height_um == MISSING_I32);
            }
        } else {
            CHECK(m->stroke_um == 110000 && (m->t_us - 2000u) % 100000u < 1000u); /* the 10 Hz schedule */
        }
    }
    CHECK(on_edges == 3 && off_edges == 3);
    /* Below the timer's resolution the output still shows the supply's opening: its 1 us pulse. */
    configured_with_command(&dev, &c, &cfg, 20);
    device_tick(&dev, 2000, &s);
    CHECK(c.telemetry == 1 && c.samples[0].valve == VALVE_SUPPLY && dev.pwm_on_us == 1);
    device_tick(&dev, 3000, &s);
    CHECK(c.telemetry == 2 && c.samples[1].valve == VALVE_EXHAUST && c.samples[1].t_us == 2001u);
}

/* Review fixes: a duty of 0, a command for a hop long flown, a clock at MISSING, a slow line. */
static void check_edge_cases(void) {
    capture_t c;
    device_t dev;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    msg_heartbeat_t hb = {0};
    uint16_t detail = 0;
    /* Duty mode, duty 0: the supply never opens (telemetry says exhaust), so no "supply open
     * without a lift-off" fault follows; the robot does not hop and the hop stalls (code 2). */
    msg_configure_t duty = {100, 200, 1, 0, 1000000};
    configured_with_command(&dev, &c, &duty, 0);
    sensors_t s = {110000, 348000}; /* below the pressurisation stroke */
    uint32_t t = 1000;
    for (int i = 0; i < 6000 && dev.armed; i++) {
        t += 1000;
        if (i % 20 == 0) host_send(&dev, KIND_HEARTBEAT, 7, buf, msg_pack_heartbeat(&hb, buf), t);
        device_tick(&dev, t, &s);
        CHECK(dev.valve == VALVE_EXHAUST && device_supply_duty_ppm(&dev) == 0);
    }
    CHECK(last_fault(&c, &detail) == FAULT_STALLED);
    CHECK(c.last_telemetry.valve == VALVE_EXHAUST);
    /* At an apex a pending command for a hop flown long ago takes the next index, never an old
     * one (reports would repeat an index). */
    armed_with_command(&dev, &c, 145000, 1000);
    dev.phase = PHASE_ASCENT;
    dev.current.hop_index = 5;
    dev.have_current = 1;
    dev.pending.hop_index = 3;
    dev.pending.control = 125000;
    dev.have_pending = 1;
    dev.max_body_um = 600000;
    s.stroke_um = 150000;
    s.body_height_um = 590000; /* 10 mm below the maximum: the apex */
    device_tick(&dev, 2000, &s);
    CHECK(dev.phase == PHASE_DESCENT && dev.current.hop_index == 6 && dev.current.control == 125000);
    /* The clock reads MISSING_U32 exactly: the telemetry is stamped 1 us earlier. */
    armed_with_command(&dev, &c, 130000, MISSING_U32 - 5000u);
    s.stroke_um = 150000;
    dev.next_telemetry_us = MISSING_U32;
    device_tick(&dev, MISSING_U32, &s);
    CHECK(c.telemetry == 1 && c.last_telemetry.t_us == MISSING_U32 - 1u);
    /* A line too slow for 10 Hz still runs at the protocol's least rate, not at 1000 Hz. */
    device_params_t slow = dev.p;
    slow.max_telemetry_hz = 8;
    device_init(&dev, &slow, capture, &c, 0);
    CHECK(dev.p.max_telemetry_hz == 10 && dev.config.telemetry_rate_hz == 10);
}

/* Mutation-testing additions: the codec's bounds, each message's enumerated ranges, and frames
 * that decode but are not v1 frames. */
/* Appends the CRC of the first `len` bytes of `raw` (which has room for it), frames it with COBS
 * and feeds it to `d`; returns the decoder's result at the delimiter. */
static frame_result_t push_with_crc(frame_decoder_t *d, uint8_t *raw, size_t len, frame_t *f) {
    uint16_t crc = crc16_ccitt_false(raw, len);
    raw[len] = (uint8_t)crc;
    raw[len + 1] = (uint8_t)(crc >> 8);
    uint8_t frame[PROTO_MAX_FRAME];
    size_t n = cobs_encode(raw, len + 2, frame, sizeof frame);
    frame[n++] = 0;
    frame_result_t r = FRAME_NONE;
    for (size_t i = 0; i < n; i++) r = frame_decoder_push(d, frame[i], f);
    return r;
}

static void check_codec_bounds(void) {
    uint8_t out[400], in[300];
    uint8_t four[4] = {0x11, 0x22, 0x00, 0x33};
    CHECK(cobs_encode(four, 4, out, 4) == 0); /* needs 5 bytes */
    CHECK(cobs_encode(four, 4, out, 5) == 5);
    /* A run of 254 non-zero bytes fills a block of code 0xFF; the rest follows in the next. */
    memset(in, 0x01, sizeof in);
    CHECK(cobs_encode(in, 300, out, sizeof out) == 302 && out[0] == 0xFF && out[255] == 47);
    uint8_t back[300];
    CHECK(cobs_decode(out, 302, back, sizeof back) == 300 && memcmp(back, in, 300) == 0);
    /* Decoding into too small an output, or a packet with a zero inside. */
    uint8_t two[] = {0x03, 0x11, 0x22};
    CHECK(cobs_decode(two, 3, back, 1) == -1);
    CHECK(cobs_decode(two, 3, back, 2) == 2);
    uint8_t with_zero[] = {0x02, 0x11, 0x01}; /* 11 00 */
    back[1] = 0xAA; /* nothing is written past the capacity */
    CHECK(cobs_decode(with_zero, 3, back, 1) == -1 && back[1] == 0xAA);
    CHECK(cobs_decode(with_zero, 3, back, 2) == 2 && back[0] == 0x11 && back[1] == 0);
    uint8_t embedded[] = {0x03, 0x11, 0x00};
    CHECK(cobs_decode(embedded, 3, back, sizeof back) == -1);
    /* A payload over 64 bytes is not framed; one of 64 (the longest COBS packet) round-trips. */
    uint8_t payload[PROTO_MAX_PAYLOAD + 1], frame[PROTO_MAX_FRAME];
    memset(payload, 0x55, sizeof payload);
    CHECK(frame_encode(KIND_TELEMETRY, 1, payload, PROTO_MAX_PAYLOAD + 1, frame) == 0);
    size_t n = frame_encode(KIND_TELEMETRY, 1, payload, PROTO_MAX_PAYLOAD, frame);
    CHECK(n == PROTO_MAX_FRAME);
    frame_decoder_t d;
    frame_decoder_init(&d);
    frame_t f;
    frame_result_t r = FRAME_NONE;
    for (size_t i = 0; i < n; i++) r = frame_decoder_push(&d, frame[i], &f);
    CHECK(r == FRAME_OK && f.len == PROTO_MAX_PAYLOAD && memcmp(f.payload, payload, PROTO_MAX_PAYLOAD) == 0);
    /* Frames with a good CRC that are not v1 frames: a header cut short, another version. */
    uint8_t raw[6] = {PROTO_VERSION, KIND_ARM, 0};
    CHECK(push_with_crc(&d, raw, 3, &f) == FRAME_BAD);
    uint8_t v2[6] = {2, KIND_ARM, 0, 0};
    CHECK(push_with_crc(&d, v2, 4, &f) == FRAME_BAD);
    v2[0] = PROTO_VERSION; /* the same frame as v1 passes */
    CHECK(push_with_crc(&d, v2, 4, &f) == FRAME_OK && f.kind == KIND_ARM && f.len == 0);
    /* Enumerated values v1 does not define: a fault's valve, a control variable, a role. */
    uint8_t fault_payload[8] = {FAULT_WATCHDOG, 3, 0, 0, 0, 0, 0, 0};
    msg_fault_t fm;
    CHECK(msg_unpack_fault(fault_payload, 8, &fm) == -1);
    fault_payload[1] = VALVE_EXHAUST;
    CHECK(msg_unpack_fault(fault_payload, 8, &fm) == 0);
    uint8_t cfg_payload[13] = {100, 0, 200, 0, 2};
    msg_configure_t cm;
    CHECK(msg_unpack_configure(cfg_payload, 13, &cm) == -1);
    cfg_payload[4] = 1;
    CHECK(msg_unpack_configure(cfg_payload, 13, &cm) == 0);
    uint8_t hello_payload[8] = {PROTO_VERSION, 2, 0, 1, 0, 0, 0, 0};
    msg_hello_t hm;
    CHECK(msg_unpack_hello(hello_payload, 8, &hm) == -1);
    hello_payload[1] = 1;
    CHECK(msg_unpack_hello(hello_payload, 8, &hm) == 0);
}

/* The configuration's other ends (the watchdog's top, the least telemetry rate, limits given in
 * the wrong order), a command below its minimum, the device's hello, the sequence numbers. */
static void check_clamps_and_replies(void) {
    capture_t c;
    device_t dev;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    armed_with_command(&dev, &c, 130000, 1000);
    host_send(&dev, KIND_DISARM, 3, buf, 0, 1000);
    msg_configure_t cfg = {5, 5000, 0, 140000, 125000};
    host_send(&dev, KIND_CONFIGURE, 4, buf, msg_pack_configure(&cfg, buf), 1000);
    CHECK(ack_status(&c, 4) == STATUS_CLAMPED);
    CHECK(dev.config.telemetry_rate_hz == 10 && dev.config.watchdog_ms == 2000);
    CHECK(dev.config.control_min == 125000 && dev.config.control_max == 140000);
    host_send(&dev, KIND_ARM, 5, buf, 0, 1000);
    msg_command_t low = {0, 100000, 200000};
    host_send(&dev, KIND_COMMAND, 6, buf, msg_pack_command(&low, buf), 1000);
    CHECK(ack_status(&c, 6) == STATUS_CLAMPED && dev.pending.control == 125000);
    /* Hello: the device's role (1) and id; each frame sent takes the next seq, wrapping. */
    device_params_t params = dev.p;
    memset(&c, 0, sizeof c);
    device_init(&dev, &params, capture, &c, 0);
    msg_hello_t host = {PROTO_VERSION, 0, 0, 1, 0};
    host_send(&dev, KIND_HELLO, 1, buf, msg_pack_hello(&host, buf), 0);
    const frame_t *hf = last_of(&c, KIND_HELLO);
    msg_hello_t me;
    CHECK(hf && msg_unpack_hello(hf->payload, hf->len, &me) == 0);
    CHECK(me.protocol_version == PROTO_VERSION && me.role == 1 && me.device_id == 7);
    host_send(&dev, KIND_ARM, 2, buf, 0, 0);
    host_send(&dev, KIND_DISARM, 3, buf, 0, 0);
    dev.tx_seq = 0xFFFF;
    host_send(&dev, KIND_DISARM, 4, buf, 0, 0);
    host_send(&dev, KIND_DISARM, 5, buf, 0, 0);
    CHECK(c.n == 5 && c.frames[0].seq == 0 && c.frames[1].seq == 1 && c.frames[2].seq == 2);
    CHECK(c.frames[3].seq == 0xFFFF && c.frames[4].seq == 0);
}

/* The watchdog: exactly watchdog_ms of silence is allowed, 1 us more is not; any valid frame
 * feeds it, not only heartbeats; a fault at a clock of MISSING_U32 is stamped 1 us earlier. */
static void check_watchdog_edges(void) {
    capture_t c;
    device_t dev;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    sensors_t s = {150000, 500000}; /* hanging in the air: no supply, no apex */
    uint16_t detail = 0;
    armed_with_command(&dev, &c, 130000, 1000);
    device_tick(&dev, 1000 + 200000u, &s);
    CHECK(dev.armed);
    device_tick(&dev, 1000 + 200001u, &s);
    CHECK(!dev.armed && last_fault(&c, &detail) == FAULT_WATCHDOG && detail == 200);
    armed_with_command(&dev, &c, 130000, 1000);
    msg_configure_t cfg = {100, 200, 0, 120000, 145000};
    uint32_t t = 1000;
    for (int i = 0; i < 600; i++) {
        t += 1000;
        if (i % 100 == 0) host_send(&dev, KIND_CONFIGURE, 7, buf, msg_pack_configure(&cfg, buf), t); /* busy */
        device_tick(&dev, t, &s);
    }
    CHECK(dev.armed && ack_status(&c, 7) == STATUS_BUSY);
    armed_with_command(&dev, &c, 130000, MISSING_U32 - 300000u);
    device_tick(&dev, MISSING_U32, &s);
    const frame_t *ff = last_of(&c, KIND_FAULT);
    msg_fault_t fault;
    CHECK(ff && msg_unpack_fault(ff->payload, ff->len, &fault) == 0);
    CHECK(fault.code == FAULT_WATCHDOG && fault.t_us == MISSING_U32 - 1u);
}

/* The hop phases at their thresholds (contact 148 mm, apex 3 mm below the maximum, the rebound
 * by the contact margin, 300 ms of supply, the stroke's slack of 5 mm below zero). */
static void check_phase_edges(void) {
    capture_t c;
    device_t dev;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    msg_heartbeat_t hb = {0};
    uint16_t detail = 0;
    sensors_t s = {150000, 500000};
    /* Touchdown below the contact stroke, not at it. */
    armed_with_command(&dev, &c, 130000, 1000);
    device_tick(&dev, 2000, &s);
    dev.phase = PHASE_DESCENT;
    s.stroke_um = 148000;
    device_tick(&dev, 3000, &s);
    CHECK(dev.phase == PHASE_DESCENT);
    s.stroke_um = 147999;
    device_tick(&dev, 4000, &s);
    CHECK(dev.phase == PHASE_STANCE && dev.touchdown_us == 4000);
    /* The rebound: the supply opens when the stroke rises more than the margin above its least. */
    armed_with_command(&dev, &c, 120000, 1000);
    s.stroke_um = 130000;
    device_tick(&dev, 2000, &s);
    CHECK(dev.phase == PHASE_STANCE && dev.valve == VALVE_EXHAUST);
    s.stroke_um = 132000;
    device_tick(&dev, 3000, &s);
    CHECK(dev.valve == VALVE_EXHAUST);
    s.stroke_um = 132001;
    device_tick(&dev, 4000, &s);
    CHECK(dev.valve == VALVE_SUPPLY && dev.phase == PHASE_PRESSURISE);
    /* Lift-off at the contact stroke itself. */
    s.stroke_um = 148000;
    device_tick(&dev, 5000, &s);
    CHECK(dev.phase == PHASE_ASCENT && dev.valve == VALVE_EXHAUST && dev.liftoff_us == 5000);
    /* The apex: more than the margin below the maximum. */
    dev.max_body_um = 600000;
    s.body_height_um = 597000;
    device_tick(&dev, 6000, &s);
    CHECK(dev.phase == PHASE_ASCENT);
    s.body_height_um = 596999;
    device_tick(&dev, 7000, &s);
    CHECK(dev.phase == PHASE_DESCENT && last_of(&c, KIND_HOP));
    /* The supply may stay open max_pressurise_us (300 ms), not 1 us more. */
    armed_with_command(&dev, &c, 130000, 1000);
    s.stroke_um = 100000;
    device_tick(&dev, 2000, &s);
    CHECK(dev.valve == VALVE_SUPPLY);
    host_send(&dev, KIND_HEARTBEAT, 3, buf, msg_pack_heartbeat(&hb, buf), 150000);
    host_send(&dev, KIND_HEARTBEAT, 4, buf, msg_pack_heartbeat(&hb, buf), 302000);
    device_tick(&dev, 302000, &s);
    CHECK(dev.armed && dev.valve == VALVE_SUPPLY);
    device_tick(&dev, 302001, &s);
    CHECK(!dev.armed && last_fault(&c, &detail) == FAULT_SENSOR && detail == 1);
    /* A stroke down to 5 mm below zero is inside the slack; below it, a sensor fault. */
    armed_with_command(&dev, &c, 130000, 1000);
    s.stroke_um = -5000;
    device_tick(&dev, 2000, &s);
    CHECK(dev.armed);
    s.stroke_um = -5001;
    device_tick(&dev, 3000, &s);
    CHECK(!dev.armed && last_fault(&c, &detail) == FAULT_SENSOR && detail == 2);
}

/* A hop's report and the telemetry's flags and hop index through one hop with a touchdown. */
static void check_hop_report_and_flags(void) {
    capture_t c;
    device_t dev;
    uint8_t buf[PROTO_MAX_PAYLOAD];
    sensors_t s = {150000, 500000};
    armed_with_command(&dev, &c, 130000, 1000);
    device_tick(&dev, 4000, &s);
    CHECK(c.last_telemetry.t_us == 4000 && (c.last_telemetry.flags & FLAG_IN_HOP) &&
          !(c.last_telemetry.flags & FLAG_GROUND));
    dev.phase = PHASE_DESCENT;
    s.stroke_um = 140000;
    device_tick(&dev, 7000, &s); /* touchdown */
    CHECK(dev.phase == PHASE_STANCE && c.last_telemetry.t_us == 7000 && (c.last_telemetry.flags & FLAG_GROUND));
    s.stroke_um = 125000;
    device_tick(&dev, 10000, &s); /* supply */
    s.stroke_um = 150000;
    device_tick(&dev, 13000, &s); /* lift-off */
    CHECK(dev.phase == PHASE_ASCENT && !(c.last_telemetry.flags & FLAG_GROUND));
    s.body_height_um = 600000;
    device_tick(&dev, 16000, &s);
    s.body_height_um = 590000;
    device_tick(&dev, 19000, &s); /* apex */
    const frame_t *hf = last_of(&c, KIND_HOP);
    msg_hop_t hop;
    CHECK(hf && msg_unpack_hop(hf->payload, hf->len, &hop) == 0);
    CHECK(hop.hop_index == 0 && hop.touchdown_t_us == 7000 && hop.liftoff_t_us == 13000 && hop.apex_t_us == 16000);
    CHECK(dev.phase == PHASE_DESCENT && dev.current.hop_index == 1);
    /* In the descent: in a hop; a command for a later hop waits, the telemetry says hop 1. */
    msg_command_t later = {5, 130000, 200000};
    host_send(&dev, KIND_COMMAND, 3, buf, msg_pack_command(&later, buf), 20000);
    device_tick(&dev, 22000, &s);
    CHECK(dev.have_pending && c.last_telemetry.t_us == 22000);
    CHECK(c.last_telemetry.hop_index == 1 && (c.last_telemetry.flags & FLAG_IN_HOP));
}

/* A tick that stalls past two telemetry periods (20 to 55 ms at 100 Hz) sends one sample late,
 * at the late tick, and the schedule resumes a period after it: no second sample 1 ms later. */
static void check_telemetry_after_a_stalled_tick(void) {
    static const device_params_t p = {
        .stroke_min_um = 120000, .stroke_max_um = 145000, .duty_max_ppm = 1000000,
        .extended_stroke_um = 150000, .contact_margin_um = 2000, .apex_margin_um = 3000,
        .hop_timeout_us = 5000000, .max_telemetry_hz = 100,
    };
    device_t dev;
    capture_t c;
    memset(&c, 0, sizeof c);
    device_init(&dev, &p, capture, &c, 0);
    sensors_t s = {150000, 500000};
    for (uint32_t t = 0; t <= 20000; t += 1000) device_tick(&dev, t, &s);
    for (uint32_t t = 55000; t <= 80000; t += 1000) device_tick(&dev, t, &s);
    static const uint32_t expected[] = {0, 10000, 20000, 55000, 65000, 75000};
    CHECK(c.telemetry == 6);
    for (int i = 0; i < 6 && i < c.telemetry; i++) CHECK(c.samples[i].t_us == expected[i]);
    /* Exactly a period late (a tick at 95 ms for the sample due at 85 ms) is behind as well. */
    int before = c.telemetry;
    device_tick(&dev, 95000, &s);
    device_tick(&dev, 96000, &s);
    device_tick(&dev, 104000, &s);
    device_tick(&dev, 105000, &s);
    CHECK(c.telemetry == before + 2);
    CHECK(c.samples[before].t_us == 95000 && c.samples[before + 1].t_us == 105000);
}

int main(int argc, char **argv) {
    check_vectors(argc > 1 ? argv[1] : "../docs/protocol.md");
    check_rejection();
    check_device();
    check_safety();
    check_ir_filter();
    check_edge_cases();
    check_command_samples();
    check_pwm_samples();
    check_garbage_does_not_feed_the_watchdog();
    check_codec_bounds();
    check_clamps_and_replies();
    check_watchdog_edges();
    check_phase_edges();
    check_hop_report_and_flags();
    check_telemetry_after_a_stalled_tick();
    if (failures) {
        fprintf(stderr, "%d checks failed\n", failures);
        return 1;
    }
    printf("firmware host tests: all passed\n");
    return 0;
}
