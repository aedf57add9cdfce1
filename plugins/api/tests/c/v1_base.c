/* A plugin of the first ABI v1 layout, built before `report` existed: it announces the
 * base size, so the host must not read the `report` entry past it (which this file's
 * vtable does fill, to catch a host that reads it anyway). */
#define TEST_NAME "v1_base"
#define TEST_STRUCT_SIZE POISE_CONTROLLER_V1_BASE_SIZE
#include "fixed_gain.c"
