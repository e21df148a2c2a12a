/* The firmware's device code (src/device.c, src/protocol.c) on a host pseudo-terminal, so that the
 * Python host driver can be tested against it over a real serial port (tests/test_firmware_pty.py).
 * The robot is a kinematic stand-in that answers the valve: it stands on its bottom stop, extends
 * while the supply is open, flies a fixed parabola (apex FLIGHT_APEX_UM above the ground), and
 * compresses at touchdown until the supply opens again. Prints the slave's path, then runs until
 * SIGTERM or SIGINT. The device clock is the host's monotonic clock. */
#define _GNU_SOURCE /* ppoll, posix_openpt */
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../src/device.h"

#define EXTENDED_UM 150000
#define BODY_OFFSET_UM 350000
#define FLIGHT_APEX_UM 200000 /* foot height at the apex of every flight */
#define EXTEND_UM_PER_MS 2000 /* stroke speed while the supply pushes (2 m/s) */
#define COMPRESS_UM_PER_MS 1000 /* stroke speed of the compression after touchdown (1 m/s) */
#define GRAVITY_UM_PER_MS2 9.81 /* 9.81 m/s^2 */

static volatile sig_atomic_t stop;
static void on_signal(int sig) {
    (void)sig;
    stop = 1;
}

static uint32_t now_us(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u);
}

/* Writes a whole frame, or drops it: a line still backed up after 2 ms (nobody reading) loses
 * the rest of the frame, which is then ended with a delimiter if one fits, so that only this
 * frame is lost (the UART drops whole frames). */
static void send_bytes(void *ctx, const uint8_t *bytes, size_t len) {
    int fd = *(int *)ctx;
    int tries = 0;
    while (len) {
        ssize_t n = write(fd, bytes, len);
        if (n > 0) {
            bytes += n;
            len -= (size_t)n;
            continue;
        }
        if (n < 0 && errno == EINTR) continue;
        if (n < 0 && errno != EAGAIN) return; /* the port is gone */
        struct pollfd p = {fd, POLLOUT, 0};
        if (tries++ < 2 && poll(&p, 1, 1) > 0) continue;
        static const uint8_t delimiter = 0;
        ssize_t ignored = write(fd, &delimiter, 1);
        (void)ignored;
        return;
    }
}

typedef enum { STANDING, EXTENDING, FLYING, COMPRESSING } motion_t;

typedef struct {
    motion_t motion;
    double stroke_um, foot_um, flight_ms, flight_total_ms;
} robot_t;

/* One millisecond of the stand-in robot under the device's valve. */
static void robot_step(robot_t *r, uint8_t valve) {
    switch (r->motion) {
    case STANDING:
    case COMPRESSING:
        if (valve == VALVE_SUPPLY) {
            r->motion = EXTENDING;
        } else if (r->motion == COMPRESSING) {
            r->stroke_um -= COMPRESS_UM_PER_MS;
            if (r->stroke_um <= 0) {
                r->stroke_um = 0;
                r->motion = STANDING;
            }
        }
        break;
    case EXTENDING:
        r->stroke_um += EXTEND_UM_PER_MS;
        if (r->stroke_um >= EXTENDED_UM) {
            r->stroke_um = EXTENDED_UM;
            r->motion = FLYING;
            r->flight_ms = 0;
            r->flight_total_ms = 2.0 * __builtin_sqrt(2.0 * FLIGHT_APEX_UM / GRAVITY_UM_PER_MS2);
        }
        break;
    case FLYING: {
        r->flight_ms += 1;
        double v0 = GRAVITY_UM_PER_MS2 * r->flight_total_ms / 2.0;
        r->foot_um = v0 * r->flight_ms - 0.5 * GRAVITY_UM_PER_MS2 * r->flight_ms * r->flight_ms;
        if (r->flight_ms >= r->flight_total_ms) {
            r->foot_um = 0;
            r->motion = COMPRESSING;
        }
        break;
    }
    }
}

int main(void) {
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) || unlockpt(master)) {
        perror("pty");
        return 1;
    }
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    /* The slave raw from the start (no echo, no line discipline) and held open, so that bytes
     * sent before the host configures the port are not echoed back into the device. */
    int slave = open(ptsname(master), O_RDWR | O_NOCTTY);
    struct termios raw;
    if (slave < 0 || tcgetattr(slave, &raw)) {
        perror("pty slave");
        return 1;
    }
    cfmakeraw(&raw);
    tcsetattr(slave, TCSANOW, &raw);
    printf("%s\n", ptsname(master));
    fflush(stdout);
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);

    static const device_params_t params = {
        .stroke_min_um = 120000, .stroke_max_um = 145000,
        .duty_min_ppm = 0, .duty_max_ppm = 1000000,
        .extended_stroke_um = EXTENDED_UM, .contact_margin_um = 2000, .apex_margin_um = 3000,
        .body_offset_um = BODY_OFFSET_UM, .stroke_duty_ppm = 1000000,
        .pressurise_stroke_um = 120000,
        .hop_timeout_us = 5000000UL,
        .max_telemetry_hz = 1000,
        .device_id = 0x328,
    };
    static device_t dev;
    device_init(&dev, &params, send_bytes, &master, now_us());
    robot_t robot = {STANDING, 0, 0, 0, 0};
    uint32_t next_tick = now_us();
    while (!stop) {
        struct pollfd p = {master, POLLIN, 0};
        int32_t wait_us = (int32_t)(next_tick - now_us());
        struct timespec until_tick = {0, wait_us > 0 ? (long)wait_us * 1000L : 0};
        /* With no host on the port the master reports a hang-up at once: wait for the tick. */
        if (ppoll(&p, 1, &until_tick, 0) > 0 && (p.revents & (POLLHUP | POLLERR))) nanosleep(&until_tick, 0);
        uint8_t buf[256];
        ssize_t n;
        while ((n = read(master, buf, sizeof buf)) > 0) {
            uint32_t t = now_us();
            for (ssize_t i = 0; i < n; i++) device_receive(&dev, buf[i], t);
        }
        while ((int32_t)(now_us() - next_tick) >= 0) {
            next_tick += 1000u;
            robot_step(&robot, dev.valve);
            sensors_t s = {(int32_t)robot.stroke_um, (int32_t)(robot.foot_um + BODY_OFFSET_UM + robot.stroke_um)};
            device_tick(&dev, now_us(), &s);
        }
    }
    close(slave);
    close(master);
    return 0;
}
