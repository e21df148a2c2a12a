/* Serial protocol v1: framing and message payloads (see protocol.h). */
#include "protocol.h"

#include <string.h>

uint16_t crc16_ccitt_false(const uint8_t *data, size_t len) {
    uint16_t crc = 0xFFFFu;
    for (size_t i = 0; i < len; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (uint8_t b = 0; b < 8; b++) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

size_t cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap) {
    if (cap < len + len / 254u + 1u) return 0;
    size_t code_at = 0, w = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = w++;
            code = 1;
        } else {
            out[w++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = w++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return w;
}

int cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap) {
    size_t r = 0, w = 0;
    while (r < len) {
        uint8_t code = in[r++];
        if (code == 0) return -1;
        size_t run = (size_t)code - 1u;
        if (r + run > len || w + run > cap) return -1;
        for (size_t i = 0; i < run; i++) {
            if (in[r + i] == 0) return -1;
            out[w++] = in[r + i];
        }
        r += run;
        if (code != 0xFF && r < len) {
            if (w >= cap) return -1;
            out[w++] = 0;
        }
    }
    return (int)w;
}

size_t frame_encode(uint8_t kind, uint16_t seq, const uint8_t *payload, size_t len, uint8_t *out) {
    uint8_t raw[PROTO_MAX_RAW];
    if (len > PROTO_MAX_PAYLOAD) return 0;
    raw[0] = PROTO_VERSION;
    raw[1] = kind;
    raw[2] = (uint8_t)(seq & 0xFF);
    raw[3] = (uint8_t)(seq >> 8);
    if (len) memcpy(raw + PROTO_HEADER, payload, len);
    size_t body = PROTO_HEADER + len;
    uint16_t crc = crc16_ccitt_false(raw, body);
    raw[body] = (uint8_t)(crc & 0xFF);
    raw[body + 1] = (uint8_t)(crc >> 8);
    size_t n = cobs_encode(raw, body + 2, out, PROTO_MAX_COBS);
    if (n == 0) return 0;
    out[n] = 0;
    return n + 1;
}

void frame_decoder_init(frame_decoder_t *d) { memset(d, 0, sizeof *d); }

frame_result_t frame_decoder_push(frame_decoder_t *d, uint8_t byte, frame_t *out) {
    if (byte != 0) {
        if (d->len < sizeof d->buf) {
            d->buf[d->len++] = byte;
        } else {
            d->overflow = 1;
        }
        return FRAME_NONE;
    }
    if (!d->overflow && d->len == 0) return FRAME_NONE; /* an idle line */
    uint8_t raw[PROTO_MAX_RAW];
    int n = d->overflow ? -1 : cobs_decode(d->buf, d->len, raw, sizeof raw);
    d->len = 0;
    d->overflow = 0;
    if (n < (int)(PROTO_HEADER + 2)) goto bad;
    uint16_t crc = (uint16_t)((uint16_t)raw[n - 2] | ((uint16_t)raw[n - 1] << 8));
    if (crc16_ccitt_false(raw, (size_t)n - 2) != crc || raw[0] != PROTO_VERSION) goto bad;
    out->kind = raw[1];
    out->seq = (uint16_t)((uint16_t)raw[2] | ((uint16_t)raw[3] << 8));
    out->len = (uint8_t)(n - 2 - (int)PROTO_HEADER);
    memcpy(out->payload, raw + PROTO_HEADER, out->len);
    d->good++;
    return FRAME_OK;
bad:
    d->bad++;
    return FRAME_BAD;
}

/* Little-endian helpers. */
static uint8_t *put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); return p + 2; }
static uint8_t *put32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
    return p + 4;
}
static uint16_t get16(const uint8_t *p) { return (uint16_t)((uint16_t)p[0] | ((uint16_t)p[1] << 8)); }
static uint32_t get32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

int msg_payload_len(uint8_t kind) {
    switch (kind) {
    case KIND_HELLO: return 8;
    case KIND_CONFIGURE: return 13;
    case KIND_ARM: case KIND_DISARM: return 0;
    case KIND_HEARTBEAT: return 4;
    case KIND_COMMAND: return 10;
    case KIND_TELEMETRY: return 16;
    case KIND_HOP: return 26;
    case KIND_FAULT: return 8;
    case KIND_ACK: return 4;
    default: return -1;
    }
}

size_t msg_pack_hello(const msg_hello_t *m, uint8_t *out) {
    out[0] = m->protocol_version; out[1] = m->role; out[2] = m->software_major; out[3] = m->software_minor;
    put32(out + 4, m->device_id);
    return 8;
}
size_t msg_pack_configure(const msg_configure_t *m, uint8_t *out) {
    uint8_t *p = put16(put16(out, m->telemetry_rate_hz), m->watchdog_ms);
    *p++ = m->control_variable;
    put32(put32(p, (uint32_t)m->control_min), (uint32_t)m->control_max);
    return 13;
}
size_t msg_pack_heartbeat(const msg_heartbeat_t *m, uint8_t *out) { put32(out, m->host_time_ms); return 4; }
size_t msg_pack_command(const msg_command_t *m, uint8_t *out) {
    put32(put32(put16(out, m->hop_index), (uint32_t)m->control), (uint32_t)m->setpoint_um);
    return 10;
}
size_t msg_pack_telemetry(const msg_telemetry_t *m, uint8_t *out) {
    uint8_t *p = put32(put32(put32(out, m->t_us), (uint32_t)m->stroke_um), (uint32_t)m->body_height_um);
    *p++ = m->valve;
    *p++ = m->flags;
    put16(p, m->hop_index);
    return 16;
}
size_t msg_pack_hop(const msg_hop_t *m, uint8_t *out) {
    uint8_t *p = put16(out, m->hop_index);
    p = put32(put32(put32(p, (uint32_t)m->control), (uint32_t)m->setpoint_um), (uint32_t)m->measured_apex_um);
    put32(put32(put32(p, m->apex_t_us), m->touchdown_t_us), m->liftoff_t_us);
    return 26;
}
size_t msg_pack_fault(const msg_fault_t *m, uint8_t *out) {
    out[0] = m->code; out[1] = m->valve;
    put16(put32(out + 2, m->t_us), m->detail);
    return 8;
}
size_t msg_pack_ack(const msg_ack_t *m, uint8_t *out) {
    out[0] = m->acked_kind; out[1] = m->status;
    put16(out + 2, m->acked_seq);
    return 4;
}

int msg_unpack_hello(const uint8_t *p, size_t len, msg_hello_t *m) {
    if (len != 8 || p[1] > 1) return -1;
    m->protocol_version = p[0]; m->role = p[1]; m->software_major = p[2]; m->software_minor = p[3];
    m->device_id = get32(p + 4);
    return 0;
}
int msg_unpack_configure(const uint8_t *p, size_t len, msg_configure_t *m) {
    if (len != 13 || p[4] > 1) return -1;
    m->telemetry_rate_hz = get16(p); m->watchdog_ms = get16(p + 2); m->control_variable = p[4];
    m->control_min = (int32_t)get32(p + 5); m->control_max = (int32_t)get32(p + 9);
    return 0;
}
int msg_unpack_heartbeat(const uint8_t *p, size_t len, msg_heartbeat_t *m) {
    if (len != 4) return -1;
    m->host_time_ms = get32(p);
    return 0;
}
int msg_unpack_command(const uint8_t *p, size_t len, msg_command_t *m) {
    if (len != 10) return -1;
    m->hop_index = get16(p); m->control = (int32_t)get32(p + 2); m->setpoint_um = (int32_t)get32(p + 6);
    return 0;
}
int msg_unpack_telemetry(const uint8_t *p, size_t len, msg_telemetry_t *m) {
    if (len != 16 || p[12] > 2) return -1;
    m->t_us = get32(p); m->stroke_um = (int32_t)get32(p + 4); m->body_height_um = (int32_t)get32(p + 8);
    m->valve = p[12]; m->flags = p[13]; m->hop_index = get16(p + 14);
    return 0;
}
int msg_unpack_hop(const uint8_t *p, size_t len, msg_hop_t *m) {
    if (len != 26) return -1;
    m->hop_index = get16(p); m->control = (int32_t)get32(p + 2); m->setpoint_um = (int32_t)get32(p + 6);
    m->measured_apex_um = (int32_t)get32(p + 10); m->apex_t_us = get32(p + 14);
    m->touchdown_t_us = get32(p + 18); m->liftoff_t_us = get32(p + 22);
    return 0;
}
int msg_unpack_fault(const uint8_t *p, size_t len, msg_fault_t *m) {
    if (len != 8 || p[0] < FAULT_WATCHDOG || p[0] > FAULT_OVERRUN || p[1] > 2) return -1;
    m->code = p[0]; m->valve = p[1]; m->t_us = get32(p + 2); m->detail = get16(p + 6);
    return 0;
}
int msg_unpack_ack(const uint8_t *p, size_t len, msg_ack_t *m) {
    if (len != 4 || p[1] > STATUS_UNKNOWN_KIND) return -1;
    m->acked_kind = p[0]; m->status = p[1]; m->acked_seq = get16(p + 2);
    return 0;
}
