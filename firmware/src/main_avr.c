/* Reference firmware of the valve controller for an ATmega328P at 16 MHz (Arduino Uno / Nano).
 *
 * Wiring (docs/protocol.md, "Reference firmware"):
 *   D2 (PD2, INT0), D3 (PD3, INT1)  quadrature encoder A, B on the leg stroke (x4 decoding)
 *   A0 (PC0, ADC0)                  IR distance sensor on the body height
 *   D9 (PB1, OC1A)                  supply solenoid driver (Timer1 PWM, 50 Hz)
 *   D10 (PB2, OC1B)                 exhaust solenoid driver (inverse of the supply while pressurising)
 *   D0/D1 (RXD/TXD)                 the host's serial line, 8N1 at BAUD (default 115200)
 * Timer0 gives a 1 kHz tick and the microsecond clock; the AVR watchdog resets a hung loop,
 * and every reset boots with the valve exhausted. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/wdt.h>

#include "device.h"

#ifndef BAUD
#define BAUD 115200UL
#endif
/* Encoder: micrometres per count; IR: height_um = IR_K / (adc - IR_ADC0) + IR_BIAS_UM. */
#ifndef ENCODER_UM_PER_COUNT
#define ENCODER_UM_PER_COUNT 100L
#endif
#ifndef IR_K
#define IR_K 60000000L
#endif
#ifndef IR_ADC0
#define IR_ADC0 20
#endif
#ifndef IR_BIAS_UM
#define IR_BIAS_UM 0L
#endif
#ifndef IR_MAX_UM
#define IR_MAX_UM 1500000L /* above any hop; a reading beyond is out of the sensor's range */
#endif
#define PWM_TOP 39999u /* 16 MHz / 8 / 40000 = 50 Hz */
_Static_assert((PWM_TOP + 1UL) * 8UL / (F_CPU / 1000000UL) == PWM_PERIOD_US, "device.c's PWM phase (telemetry) is the timer's");

static volatile uint32_t ms_count;
static volatile int32_t encoder_count;
static volatile uint8_t encoder_state;
static volatile uint8_t rx_buf[128], tx_buf[256];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;
static uint32_t tx_dropped;

ISR(TIMER0_COMPA_vect) { ms_count++; }

static uint32_t now_us(void) {
    uint8_t sreg = SREG;
    cli();
    uint32_t ms = ms_count;
    uint8_t t = TCNT0;
    if ((TIFR0 & _BV(OCF0A)) && t < 249) ms++; /* a tick pending while interrupts were off */
    SREG = sreg;
    return ms * 1000u + (uint32_t)t * 4u;
}

/* x4 quadrature: index (previous AB << 2 | current AB) -> -1, 0, +1. */
static const int8_t QUAD[16] = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};
static void encoder_update(void) {
    uint8_t ab = (uint8_t)((PIND >> 2) & 0x03);
    encoder_count += QUAD[(encoder_state << 2) | ab];
    encoder_state = ab;
}
ISR(INT0_vect) { encoder_update(); }
ISR(INT1_vect) { encoder_update(); }

ISR(USART_RX_vect) {
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & 127);
    if (next != rx_tail) {
        rx_buf[rx_head] = b;
        rx_head = next;
    }
}
ISR(USART_UDRE_vect) {
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)(tx_tail + 1);
}

/* Queues a whole frame, or drops it when the line is backed up (the host counts the gap). */
static void uart_send(void *ctx, const uint8_t *bytes, size_t len) {
    (void)ctx;
    uint8_t free_bytes = (uint8_t)(tx_tail - tx_head - 1);
    if (len > free_bytes) {
        tx_dropped++;
        return;
    }
    for (size_t i = 0; i < len; i++) {
        tx_buf[tx_head] = bytes[i];
        tx_head = (uint8_t)(tx_head + 1);
    }
    UCSR0B |= _BV(UDRIE0);
}

/* The PWM runs while the supply is commanded with a duty above zero. Entering it starts a fresh
 * period at once, on-time first, as the simulator's PWM does: connected mid-period, the first
 * on-time would wait for the timer's next wrap, up to 20 ms. A zero duty is the off state
 * (exhaust) without PWM (OCR1A = 0 would still pulse the supply for one timer clock a period). */
static uint8_t pwm_running;
static void valve_output(uint8_t valve, int32_t duty_ppm) {
    uint32_t duty = (uint32_t)(duty_ppm < 0 ? 0 : (duty_ppm > 1000000 ? 1000000 : duty_ppm));
    uint16_t ocr = (uint16_t)((duty / 100u * (PWM_TOP + 1u)) / 10000u);
    if (duty > 0 && ocr == 0) ocr = 1; /* the shortest pulse the timer makes, not none */
    if (valve == VALVE_SUPPLY && ocr > 0) {
        OCR1A = ocr; /* double-buffered: a new duty takes effect at the next period */
        OCR1B = ocr;
        if (!pwm_running) {
            /* Pins to the compare outputs first, then the counter to TOP: it wraps to BOTTOM on the
             * next timer clock, which loads OCR1x and sets OC1A (supply on), clears OC1B (exhaust
             * off). Interrupts off, so that the wrap cannot come before the pins are connected
             * (it would leave the outputs at their stale latches for a whole period). */
            uint8_t sreg = SREG;
            cli();
            TCCR1A = _BV(COM1A1) | _BV(COM1B1) | _BV(COM1B0) | _BV(WGM11); /* A normal, B inverted */
            TCNT1 = PWM_TOP;
            SREG = sreg;
            pwm_running = 1;
        }
    } else {
        TCCR1A = _BV(WGM11); /* pins back to PORTB */
        pwm_running = 0;
        uint8_t exhaust = valve == VALVE_EXHAUST || valve == VALVE_SUPPLY; /* supply at duty 0: off state */
        PORTB = (uint8_t)((PORTB & (uint8_t)~(_BV(PB1) | _BV(PB2))) | (exhaust ? _BV(PB2) : 0));
    }
}

static const ir_curve_t ir_curve = {IR_K, IR_BIAS_UM, IR_ADC0, IR_MAX_UM};
static ir_filter_t ir_filter;
static int32_t read_ir_um(void) {
    if (ADCSRA & _BV(ADSC)) return ir_filter.filtered_um; /* conversion still running */
    int16_t adc = (int16_t)ADC;
    ADCSRA |= _BV(ADSC);
    return ir_filter_update(&ir_filter, &ir_curve, adc);
}

int main(void) {
    /* Valve to exhaust before anything else. */
    DDRB |= _BV(PB1) | _BV(PB2);
    PORTB = (uint8_t)((PORTB & (uint8_t)~_BV(PB1)) | _BV(PB2));
    MCUSR = 0;
    wdt_enable(WDTO_60MS);

    TCCR0A = _BV(WGM01); /* CTC, 16 MHz / 64 / 250 = 1 kHz */
    OCR0A = 249;
    TCCR0B = _BV(CS01) | _BV(CS00);
    TIMSK0 = _BV(OCIE0A);

    ICR1 = PWM_TOP; /* Timer1 fast PWM (mode 14), prescaler 8 */
    TCCR1A = _BV(WGM11);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);

    DDRD &= (uint8_t)~(_BV(PD2) | _BV(PD3));
    PORTD |= _BV(PD2) | _BV(PD3); /* encoder pull-ups */
    EICRA = _BV(ISC00) | _BV(ISC10); /* any edge */
    EIMSK = _BV(INT0) | _BV(INT1);
    encoder_state = (uint8_t)((PIND >> 2) & 0x03);

    ADMUX = _BV(REFS0); /* AVcc reference, ADC0 */
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0) | _BV(ADSC);

    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)((F_CPU + 4UL * BAUD) / (8UL * BAUD) - 1UL);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);

    static const device_params_t params = {
        .stroke_min_um = 120000, .stroke_max_um = 145000,
        .duty_min_ppm = 0, .duty_max_ppm = 1000000,
        .extended_stroke_um = 150000, .contact_margin_um = 2000, .apex_margin_um = 3000,
        .body_offset_um = 350000, .stroke_duty_ppm = 1000000,
        .pressurise_stroke_um = 120000, /* the `default` preset's pressurise_stroke_m */
        .hop_timeout_us = 5000000UL,
        /* 24-byte telemetry frames at 80 % of the line: 384 Hz at 115200 baud. */
        .max_telemetry_hz = (uint16_t)(BAUD / 300UL > 1000UL ? 1000UL : BAUD / 300UL),
        .device_id = 0x328,
    };
    static device_t dev;
    sei();
    device_init(&dev, &params, uart_send, 0, now_us());
    ir_filter_init(&ir_filter);

    uint32_t last_ms = 0;
    for (;;) {
        while (rx_tail != rx_head) {
            uint8_t b = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) & 127);
            device_receive(&dev, b, now_us());
        }
        uint8_t sreg = SREG;
        cli();
        uint32_t ms = ms_count;
        int32_t count = encoder_count;
        SREG = sreg;
        if (ms != last_ms) {
            last_ms = ms;
            sensors_t s = {count * ENCODER_UM_PER_COUNT, read_ir_um()};
            device_tick(&dev, now_us(), &s);
            valve_output(dev.valve, device_supply_duty_ppm(&dev));
            wdt_reset(); /* only after a tick: a 1 kHz tick that stopped resets the board (valve off) */
        }
    }
}
