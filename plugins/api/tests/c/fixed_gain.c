/* Test plugin: a fixed-gain state feedback u = -K (x - [r,0,0,0]) that ignores the gains
 * it is passed. The fault plugins include this file with one behaviour switched. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "poise_plugin.h"

#ifndef TEST_NAME
#define TEST_NAME "fixed_gain"
#endif
#ifndef TEST_ABI_VERSION
#define TEST_ABI_VERSION POISE_ABI_VERSION
#endif
#ifndef TEST_STRUCT_SIZE
#define TEST_STRUCT_SIZE sizeof(PoiseControllerV1)
#endif
#ifndef TEST_STEP_FN
#define TEST_STEP_FN step
#endif
#ifndef TEST_ENTRY
#define TEST_ENTRY poise_controller_v1
#endif

/* Must equal poise_plugin::testing::FIXED_GAIN_K. */
static const double K[4] = {-1.0, -20.0, -0.5, -1.5};

typedef struct {
    int32_t code;    /* what step returns (error_status with code=...) */
    uint32_t status; /* what step reports */
    long resets;
    double u_fb_v;   /* the last step's output (no compensation to take out) */
} Inst;

/* Value of `key` in "key=value" lines, or NULL. */
static const char *param(const char *params, const char *key, char *buf, size_t len) {
    size_t klen = strlen(key);
    const char *line = params;
    while (line && *line) {
        const char *end = strchr(line, '\n');
        size_t n = end ? (size_t)(end - line) : strlen(line);
        if (n > klen && strncmp(line, key, klen) == 0 && line[klen] == '=') {
            size_t v = n - klen - 1;
            if (v >= len) v = len - 1;
            memcpy(buf, line + klen + 1, v);
            buf[v] = '\0';
            return buf;
        }
        line = end ? end + 1 : NULL;
    }
    return NULL;
}

static void *create(const char *params, char *err, size_t err_len) {
    char buf[64];
    if (params && param(params, "fail", buf, sizeof buf)) {
        snprintf(err, err_len, "asked to fail: %s", buf);
        return NULL;
    }
    Inst *p = calloc(1, sizeof *p);
    if (!p) {
        snprintf(err, err_len, "out of memory");
        return NULL;
    }
    p->u_fb_v = NAN;
#ifdef TEST_ERROR_STATUS
    p->status = POISE_STATUS_FAULT;
    if (params && param(params, "code", buf, sizeof buf)) {
        p->code = (int32_t)strtol(buf, NULL, 10);
        p->status = POISE_STATUS_OK;
    }
#endif
    return p;
}

static int32_t reset(void *inst, const double *x, double r) {
    (void)r;
    if (!inst || !x) return POISE_E_NULL;
    ((Inst *)inst)->resets++;
    return POISE_OK;
}

static int32_t step(void *inst, const PoiseStepInput *in, const PoiseGains *gains,
                    PoiseStepOutput *out) {
    (void)gains;
    if (!inst || !in || !out) return POISE_E_NULL;
    Inst *p = inst;
    double e[4] = {in->x[0] - in->r_rad, in->x[1], in->x[2], in->x[3]};
    double u = 0.0;
    for (int i = 0; i < 4; i++) u -= K[i] * e[i];
    p->u_fb_v = u;
    out->u_v = u;
    out->status = p->status;
    return p->code;
}

static int32_t nan_step(void *inst, const PoiseStepInput *in, const PoiseGains *gains,
                        PoiseStepOutput *out) {
    int32_t rc = step(inst, in, gains, out);
    out->u_v = NAN;
    return rc;
}

/* The last output, and no integral state. */
static int32_t report(void *inst, PoiseStepReport *out) {
    if (!inst || !out) return POISE_E_NULL;
    out->u_fb_v = ((const Inst *)inst)->u_fb_v;
    out->x_int = NAN;
    return POISE_OK;
}

static void destroy(void *inst) { free(inst); }

/* Replies {"K":[...],"request":<request>}, so a long request needs a long reply. */
static int32_t design(const char *request, char *out, size_t out_len) {
    if (!request) return POISE_E_NULL;
    const char *head = "{\"K\":[-1,-20,-0.5,-1.5],\"request\":";
    size_t need = strlen(head) + strlen(request) + 2;
    if (strcmp(request, "fail") == 0) {
        snprintf(out, out_len, "cannot design from `fail`");
        return POISE_E_FAILED;
    }
    if (need > out_len) return (int32_t)need;
    snprintf(out, out_len, "%s%s}", head, request);
    return POISE_OK;
}

static const PoiseControllerV1 VTABLE = {
    .abi_version = TEST_ABI_VERSION,
    .struct_size = (uint32_t)(TEST_STRUCT_SIZE),
    .name = TEST_NAME,
    .description = "fixed-gain C test plugin",
    .param_schema = "[{\"name\":\"fail\",\"type\":\"string\",\"default\":\"\",\"unit\":\"\","
                    "\"description\":\"create fails with this message\"}]",
    .create = create,
    .reset = reset,
    .step = TEST_STEP_FN,
    .destroy = destroy,
    .design = design,
    /* Read only when struct_size covers it (not by v1_base). */
    .report = report,
};

/* Referenced so the variants that do not use it build warning-free. */
static const void *const unused[] = {(const void *)nan_step, (const void *)step};

POISE_EXPORT const PoiseControllerV1 *TEST_ENTRY(void) {
    (void)unused;
    return &VTABLE;
}
