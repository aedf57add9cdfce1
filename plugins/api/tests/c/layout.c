/* Prints the layout of every ABI type and the value of every constant as `key value`
 * lines, for comparison with the Rust definitions (tests/layout.rs). */
#include <stddef.h>
#include <stdio.h>

#include "poise_plugin.h"

#define SIZE(T) printf("size " #T " %zu\nalign " #T " %zu\n", sizeof(T), _Alignof(T))
#define OFF(T, f) printf("offset " #T "." #f " %zu\n", offsetof(T, f))
#define CONST(c) printf("const " #c " %lld\n", (long long)(c))

int main(void) {
    SIZE(PoiseStepInput);
    OFF(PoiseStepInput, tick);
    OFF(PoiseStepInput, dt_s);
    OFF(PoiseStepInput, x);
    OFF(PoiseStepInput, r_rad);

    SIZE(PoiseGains);
    OFF(PoiseGains, id);
    OFF(PoiseGains, len);
    OFF(PoiseGains, _reserved);
    OFF(PoiseGains, values);

    SIZE(PoiseStepOutput);
    OFF(PoiseStepOutput, u_v);
    OFF(PoiseStepOutput, status);
    OFF(PoiseStepOutput, _reserved);

    SIZE(PoiseStepReport);
    OFF(PoiseStepReport, u_fb_v);
    OFF(PoiseStepReport, x_int);

    SIZE(PoiseControllerV1);
    OFF(PoiseControllerV1, abi_version);
    OFF(PoiseControllerV1, struct_size);
    OFF(PoiseControllerV1, name);
    OFF(PoiseControllerV1, description);
    OFF(PoiseControllerV1, param_schema);
    OFF(PoiseControllerV1, create);
    OFF(PoiseControllerV1, reset);
    OFF(PoiseControllerV1, step);
    OFF(PoiseControllerV1, destroy);
    OFF(PoiseControllerV1, design);
    OFF(PoiseControllerV1, report);

    CONST(POISE_ABI_VERSION);
    CONST(POISE_STATE_DIM);
    CONST(POISE_MAX_GAINS);
    CONST(POISE_OK);
    CONST(POISE_E_NULL);
    CONST(POISE_E_INVALID);
    CONST(POISE_E_PANIC);
    CONST(POISE_E_FAILED);
    CONST(POISE_STATUS_OK);
    CONST(POISE_STATUS_FAULT);
    CONST(POISE_STATUS_BAD_GAINS);
    CONST(POISE_CONTROLLER_V1_BASE_SIZE);
    printf("entry %s\n", POISE_ENTRY_SYMBOL);
    return 0;
}
