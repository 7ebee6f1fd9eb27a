/* A plugin whose outcomes are well-formed JSON but contradict themselves:
 * a failure without a failure record, and a success with negative
 * timings. The host must refuse both. */
#include "common.h"

static int32_t plugin_describe(void *executor, char **out) {
    (void)executor;
    *out = copy_string("{\"name\":\"contradictory\",\"version\":\"0.1.0\","
                       "\"slots\":[{\"slot\":\"pick\",\"kind\":\"point\"}]}");
    return PVLA_STATUS_OK;
}

/* The pick target's x chooses which contradiction to return. */
static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    if (request->targets[0].position[0] > 0.0) {
        *out = copy_string("{\"success\":false}");
    } else {
        *out = copy_string("{\"success\":true,\"timings\":{\"planning_s\":-0.5,\"execution_s\":0}}");
    }
    return PVLA_STATUS_OK;
}
