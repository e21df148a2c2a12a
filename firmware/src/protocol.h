/* Serial protocol v1 (docs/protocol.md): COBS framing, CRC-16/CCITT-FALSE, message payloads.
 * Portable C99 without allocation: the firmware and the host unit test share this file. */
#ifndef HOPPER_PROTOCOL_H
#define HOPPER_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#define PROTO_VERSION 1u
#define PROTO_MAX_PAYLOAD 64u
#define PROTO_HEADER 4u
#define PROTO_MAX_RAW (PROTO_HEADER + PROTO_MAX_PAYLOAD + 2u)
#define PROTO_MAX_COBS (PROTO_MAX_RAW + PROTO_MAX_RAW / 254u + 1u)
#define PROTO_MAX_FRAME (PROTO_MAX_COBS + 1u)

enum {
    KIND_HELLO = 0x01, KIND_CONFIGURE, KIND_ARM, KIND_DISARM, KIND_HEARTBEAT,
    KIND_COMMAND, KIND_TELEMETRY, KIND_HOP, KIND_FAULT, KIND_ACK
};
enum { STATUS_OK, STATUS_CLAMPED, STATUS_NOT_ARMED, STATUS_BAD_PAYLOAD, STATUS_BUSY, STATUS_UNKNOWN_KIND };
enum { FAULT_WATCHDOG = 1, FAULT_STALLED, FAULT_SENSOR, FAULT_OVERRUN };
enum { VALVE_CLOSED, VALVE_SUPPLY, VALVE_EXHAUST };
#define FLAG_ARMED 0x01u
#define FLAG_FAULT 0x02u
#define FLAG_GROUND 0x04u
#define FLAG_IN_HOP 0x08u
#define MISSING_I32 INT32_MIN
#define MISSING_U32 UINT32_MAX

uint16_t crc16_ccitt_false(const uint8_t *data, size_t len);
/* Returns the encoded length, or 0 if out (capacity cap) is too small. */
size_t cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);
/* Returns the decoded length, or -1 for a malformed packet or a too small output. */
int cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* A whole frame, delimiter included, into out (at least PROTO_MAX_FRAME bytes); 0 on error. */
size_t frame_encode(uint8_t kind, uint16_t seq, const uint8_t *payload, size_t len, uint8_t *out);

typedef struct {
    uint8_t kind;
    uint16_t seq;
    uint8_t len;
    uint8_t payload[PROTO_MAX_PAYLOAD];
} frame_t;

typedef enum { FRAME_NONE, FRAME_OK, FRAME_BAD } frame_result_t;

typedef struct {
    uint8_t buf[PROTO_MAX_COBS];
    uint8_t len;
    uint8_t overflow;
    uint32_t good;
    uint32_t bad;
} frame_decoder_t;

void frame_decoder_init(frame_decoder_t *d);
/* Feeds one byte; at a delimiter returns FRAME_OK (out filled) or FRAME_BAD (counted). */
frame_result_t frame_decoder_push(frame_decoder_t *d, uint8_t byte, frame_t *out);

/* Message payloads. */
typedef struct { uint8_t protocol_version, role, software_major, software_minor; uint32_t device_id; } msg_hello_t;
typedef struct {
    uint16_t telemetry_rate_hz, watchdog_ms;
    uint8_t control_variable;
    int32_t control_min, control_max;
} msg_configure_t;
typedef struct { uint32_t host_time_ms; } msg_heartbeat_t;
typedef struct { uint16_t hop_index; int32_t control, setpoint_um; } msg_command_t;
typedef struct {
    uint32_t t_us;
    int32_t stroke_um, body_height_um;
    uint8_t valve, flags;
    uint16_t hop_index;
} msg_telemetry_t;
typedef struct {
    uint16_t hop_index;
    int32_t control, setpoint_um, measured_apex_um;
    uint32_t apex_t_us, touchdown_t_us, liftoff_t_us;
} msg_hop_t;
typedef struct { uint8_t code, valve; uint32_t t_us; uint16_t detail; } msg_fault_t;
typedef struct { uint8_t acked_kind, status; uint16_t acked_seq; } msg_ack_t;

/* The fixed payload length of a kind, or -1 for an unknown kind. */
int msg_payload_len(uint8_t kind);

/* Packing: each returns the payload length written to out (at least PROTO_MAX_PAYLOAD bytes). */
size_t msg_pack_hello(const msg_hello_t *m, uint8_t *out);
size_t msg_pack_configure(const msg_configure_t *m, uint8_t *out);
size_t msg_pack_heartbeat(const msg_heartbeat_t *m, uint8_t *out);
size_t msg_pack_command(const msg_command_t *m, uint8_t *out);
size_t msg_pack_telemetry(const msg_telemetry_t *m, uint8_t *out);
size_t msg_pack_hop(const msg_hop_t *m, uint8_t *out);
size_t msg_pack_fault(const msg_fault_t *m, uint8_t *out);
size_t msg_pack_ack(const msg_ack_t *m, uint8_t *out);

/* Unpacking: 0 on success, -1 for a wrong length or an undefined enumerated value. */
int msg_unpack_hello(const uint8_t *p, size_t len, msg_hello_t *m);
int msg_unpack_configure(const uint8_t *p, size_t len, msg_configure_t *m);
int msg_unpack_heartbeat(const uint8_t *p, size_t len, msg_heartbeat_t *m);
int msg_unpack_command(const uint8_t *p, size_t len, msg_command_t *m);
int msg_unpack_telemetry(const uint8_t *p, size_t len, msg_telemetry_t *m);
int msg_unpack_hop(const uint8_t *p, size_t len, msg_hop_t *m);
int msg_unpack_fault(const uint8_t *p, size_t len, msg_fault_t *m);
int msg_unpack_ack(const uint8_t *p, size_t len, msg_ack_t *m);

#endif
