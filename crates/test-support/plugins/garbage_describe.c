/* A plugin whose describe returns text that is not JSON. */
#include "common.h"

static int32_t plugin_describe(void *executor, char **out) {
    (void)executor;
    *out = copy_string("{\"name\": \"garbage\", \"version\": 0.1, slots: [pick]");
    return PVLA_STATUS_OK;
}

EXECUTE_ANSWERS("{\"done\":true}")
