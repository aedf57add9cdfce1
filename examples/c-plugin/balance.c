/*
 * A poise controller plugin in plain C, from the shipped header only:
 *
 *     u = -K (x - [r, 0, 0, 0]) + b phi_dot + c sgn(u0),   u0 = -K (x - x_ref) + b phi_dot
 *
 * the state feedback of the Rust plugins with their friction compensation (the sign of the
 * Coulomb term follows the uncompensated command, as the reference firmware did). K is not
 * built in: the daemon owns the gains ([controller] gains = [...], or `poise gains set`)
 * and passes them to every step, so a gain change is a pointer swap between two ticks.
 *
 * Create parameters ("key=value" lines): friction_b [V/(rad/s)], default 0.19;
 * friction_c [V], default 0.4.
 *
 * Build:  cc -shared -fPIC -O2 -Wall -Wextra -Werror -I plugins/api/include \
 *            examples/c-plugin/balance.c -o libpoise_plugin_balance.so
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "poise_plugin.h"

typedef struct {
    double friction_b;
    double friction_c;
    double u_fb_v; /* the last step's -K (x - x_ref), for report */
} Balance;

static const char SCHEMA[] =
    "[{\"name\":\"friction_b\",\"type\":\"f64\",\"default\":0.19,\"unit\":\"V/(rad/s)\","
    "\"description\":\"viscous compensation b: adds b*phi_dot\"},"
    "{\"name\":\"friction_c\",\"type\":\"f64\",\"default\":0.4,\"unit\":\"V\","
    "\"description\":\"Coulomb compensation c: adds c*sgn(u0)\"}]";

/* Parse "key=value" lines; unknown keys and non-numbers are errors (named in err). */
static int parse_params(const char *params, Balance *b, char *err, size_t err_len) {
    const char *line = params;
    while (line && *line) {
        const char *end = strchr(line, '\n');
        size_t n = end ? (size_t)(end - line) : strlen(line);
        char buf[128];
        if (n >= sizeof buf) {
            snprintf(err, err_len, "parameter line too long");
            return -1;
        }
        memcpy(buf, line, n);
        buf[n] = '\0';
        line = end ? end + 1 : NULL;
        if (buf[0] == '\0' || buf[0] == '#') continue;
        char *eq = strchr(buf, '=');
        if (!eq) {
            snprintf(err, err_len, "expected key=value, got `%s`", buf);
            return -1;
        }
        *eq = '\0';
        char *rest;
        double v = strtod(eq + 1, &rest);
        if (rest == eq + 1 || *rest != '\0' || v < 0.0) {
            snprintf(err, err_len, "parameter `%s`: expected a number >= 0, got `%s`", buf, eq + 1);
            return -1;
        }
        if (strcmp(buf, "friction_b") == 0) {
            b->friction_b = v;
        } else if (strcmp(buf, "friction_c") == 0) {
            b->friction_c = v;
        } else {
            snprintf(err, err_len, "unknown parameter `%s` (known: friction_b, friction_c)", buf);
            return -1;
        }
    }
    return 0;
}

static void *create(const char *params, char *err, size_t err_len) {
    Balance cfg = {0.19, 0.4, NAN};
    if (parse_params(params, &cfg, err, err_len) != 0) return NULL;
    Balance *b = malloc(sizeof *b);
    if (!b) {
        snprintf(err, err_len, "out of memory");
        return NULL;
    }
    *b = cfg;
    return b;
}

static int32_t reset(void *inst, const double *x, double r) {
    (void)r;
    /* Stateless: any start is bumpless. */
    return (inst && x) ? POISE_OK : POISE_E_NULL;
}

static double sgn(double v) { return (v > 0.0) - (v < 0.0); }

static int32_t step(void *inst, const PoiseStepInput *in, const PoiseGains *g,
                    PoiseStepOutput *out) {
    if (!inst || !in || !g || !out) return POISE_E_NULL;
    out->u_v = 0.0;
    out->_reserved = 0;
    if (g->len > POISE_MAX_GAINS) return POISE_E_INVALID;
    if (g->len != POISE_STATE_DIM) {
        out->status = POISE_STATUS_BAD_GAINS;
        return POISE_OK;
    }
    Balance *b = inst;
    const double *k = g->values, *x = in->x;
    double e[4] = {x[0] - in->r_rad, x[1], x[2], x[3]};
    b->u_fb_v = -(k[0] * e[0] + k[1] * e[1] + k[2] * e[2] + k[3] * e[3]);
    double u0 = b->u_fb_v + b->friction_b * x[2];
    out->u_v = u0 + b->friction_c * sgn(u0);
    out->status = POISE_STATUS_OK;
    return POISE_OK;
}

/* What the last step computed before its friction compensation (recorded by the daemon
 * as u_fb_v, so `poise tune dd` can tell the law from an excitation); no integrator. */
static int32_t report(void *inst, PoiseStepReport *out) {
    if (!inst || !out) return POISE_E_NULL;
    out->u_fb_v = ((const Balance *)inst)->u_fb_v;
    out->x_int = NAN;
    return POISE_OK;
}

static void destroy(void *inst) { free(inst); }

static const PoiseControllerV1 VTABLE = {
    .abi_version = POISE_ABI_VERSION,
    .struct_size = sizeof(PoiseControllerV1),
    .name = "balance",
    .description = "C example: state feedback u = -K (x - x_ref) + b phi_dot + c sgn, K from the daemon",
    .param_schema = SCHEMA,
    .create = create,
    .reset = reset,
    .step = step,
    .destroy = destroy,
    .design = NULL,
    .report = report,
};

POISE_EXPORT const PoiseControllerV1 *poise_controller_v1(void) { return &VTABLE; }
