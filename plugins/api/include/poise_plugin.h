/*
 * poise_plugin.h: the C ABI of poise controller plugins, version 1.
 *
 * A plugin is a shared library exporting one function, poise_controller_v1, that returns
 * a pointer to a static, immutable PoiseControllerV1 vtable. The host (poised) checks
 * abi_version and struct_size before it touches anything else.
 *
 * Kept by hand: it must match plugins/api/src/abi.rs exactly (a test compares sizes and
 * offsets of every field, and the values of every constant).
 *
 * Threading: create and design may be called from any thread, concurrently. An instance
 * is used by one thread at a time but may move between threads (created on a worker,
 * stepped on the real-time thread, destroyed on a worker).
 *
 * Real time: reset and step run on the 100 Hz real-time thread. They must not allocate,
 * lock, block or print, and must return quickly.
 */
#ifndef POISE_PLUGIN_H
#define POISE_PLUGIN_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define POISE_ABI_VERSION 1u
#define POISE_ENTRY_SYMBOL "poise_controller_v1"
#define POISE_STATE_DIM 4
#define POISE_MAX_GAINS 16

/* Return codes of reset, step and design (int32_t). */
#define POISE_OK 0
#define POISE_E_NULL (-1)        /* a required pointer argument was NULL */
#define POISE_E_INVALID (-2)     /* an argument is malformed (e.g. gains.len > 16) */
#define POISE_E_PANIC (-3)       /* the plugin caught an internal panic/exception; the
                                    instance is dead and only destroy is valid */
#define POISE_E_FAILED (-4)      /* design: the request failed; out holds the message */
/* design only: a return value > 0 is the buffer size (bytes, including the NUL) the
 * reply needs; out_len was too small and out holds nothing usable. */

/* PoiseStepOutput.status (uint32_t): 0 = u_v is valid; anything else is a fault the
 * supervisor acts on (u = 0, disarm, report). Values >= 256 are plugin-specific. */
#define POISE_STATUS_OK 0u
#define POISE_STATUS_FAULT 1u     /* the controller cannot produce a valid output */
#define POISE_STATUS_BAD_GAINS 2u /* the gain set does not fit this controller */

/* State x = [phi, theta, phi_dot, theta_dot] in rad and rad/s (wheel angle, body pitch). */
typedef struct PoiseStepInput {
    uint64_t tick;     /* tick index k of the loop */
    double dt_s;       /* period of this tick [s] (nominally 0.01) */
    double x[4];       /* estimated state */
    double r_rad;      /* wheel-angle reference r(t) [rad] */
} PoiseStepInput;

/* Owned by the host; valid for the duration of one step call only. */
typedef struct PoiseGains {
    uint64_t id;          /* identifies the gain set (reported with every sample) */
    uint32_t len;         /* number of valid entries in values, <= POISE_MAX_GAINS */
    uint32_t _reserved;   /* zero; explicit padding */
    double values[16];    /* values[0..len]; for state feedback K = values[0..4] */
} PoiseGains;

typedef struct PoiseStepOutput {
    double u_v;           /* motor voltage command [V] */
    uint32_t status;      /* POISE_STATUS_* */
    uint32_t _reserved;   /* zero; explicit padding */
} PoiseStepOutput;

/* What report writes about the last step. */
typedef struct PoiseStepReport {
    double u_fb_v;        /* output before the plugin's own compensation (friction, ...):
                             the feedback part -K.(x - x_ref) - K5.x5 [V]; NAN if unknown */
    double x_int;         /* integral state x5 = integral of (phi - r) dt the last step
                             used [rad s]; NAN without integral action */
} PoiseStepReport;

/* struct_size of a version-1 vtable that ends after `design` (built before `report`
 * existed): the host accepts it and sizeof(PoiseControllerV1). */
#define POISE_CONTROLLER_V1_BASE_SIZE 72u

typedef struct PoiseControllerV1 {
    uint32_t abi_version;        /* POISE_ABI_VERSION */
    uint32_t struct_size;        /* sizeof(PoiseControllerV1) */
    const char *name;            /* UTF-8, NUL-terminated, static */
    const char *description;     /* UTF-8, NUL-terminated, static */
    /* JSON array describing the create parameters, each an object with
     * "name", "type" ("f64"|"bool"|"u64"|"string"), "default", "unit", "description". */
    const char *param_schema;
    /* params: "key=value" lines (UTF-8, NUL-terminated; NULL = none; blank lines and
     * lines starting with '#' are ignored). Returns an instance, or NULL
     * with a NUL-terminated message written into err[0..err_len]. */
    void *(*create)(const char *params, char *err, size_t err_len);
    /* Bumpless start from the current state x (4 doubles) and reference r [rad]. */
    int32_t (*reset)(void *inst, const double *x, double r);
    /* One control tick: writes out->u_v and out->status. */
    int32_t (*step)(void *inst, const PoiseStepInput *input, const PoiseGains *gains,
                    PoiseStepOutput *out);
    void (*destroy)(void *inst);
    /* Optional (may be NULL): offline design. request_json in, JSON reply (or an error
     * message, with POISE_E_FAILED) into out[0..out_len], NUL-terminated. */
    int32_t (*design)(const char *request_json, char *out, size_t out_len);
    /* Optional (may be NULL; absent when struct_size is POISE_CONTROLLER_V1_BASE_SIZE):
     * what the last step computed, for the host's recordings. Real time, like step. */
    int32_t (*report)(void *inst, PoiseStepReport *out);
} PoiseControllerV1;

/* The one exported entry point of a plugin; mark its definition POISE_EXPORT so it stays
 * visible when the plugin is built with -fvisibility=hidden. */
#if defined(__GNUC__)
#define POISE_EXPORT __attribute__((visibility("default")))
#else
#define POISE_EXPORT
#endif
typedef const PoiseControllerV1 *(*PoiseControllerEntryV1)(void);
POISE_EXPORT const PoiseControllerV1 *poise_controller_v1(void);

#ifdef __cplusplus
}
#endif

#endif /* POISE_PLUGIN_H */
