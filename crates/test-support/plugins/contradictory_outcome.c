/* A plugin whose steps are well-formed JSON but break the rules: a
 * failure without done, and negative timings. The host must refuse both. */
#include "common.h"

DESCRIBE_NAMED("contradictory")

/* The pick target's x chooses which contradiction to return. */
static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    if (request->targets[0].position[0] > 0.0) {
        *out = copy_string("{\"done\":false,\"failure\":{\"stage\":\"planning\",\"reason\":\"no plan\"}}");
    } else {
        *out = copy_string("{\"done\":true,\"timings\":{\"planning_s\":-0.5,\"execution_s\":0}}");
    }
    return PVLA_STATUS_OK;
}
