/* Announces a vtable 8 bytes shorter than the first ABI v1 layout (as if built without
 * `design`): neither v1 size. */
#define TEST_NAME "short_vtable"
#define TEST_STRUCT_SIZE (POISE_CONTROLLER_V1_BASE_SIZE - sizeof(void *))
#include "fixed_gain.c"
