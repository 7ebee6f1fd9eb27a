/* A plugin that forgets to check its targets: it answers done for any
 * request, NaN included. The host must refuse NaN before it gets here, and
 * the conformance suite must flag it. */
#include "common.h"

static int32_t plugin_describe(void *executor, char **out) {
    (void)executor;
    *out = copy_string("{\"name\":\"accepts-nan\"" DESCRIPTION_TAIL);
    return PVLA_STATUS_OK;
}

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    (void)request;
    *out = copy_string("{\"commands\":[],\"done\":true,\"timings\":{\"planning_s\":0,\"execution_s\":0}}");
    return PVLA_STATUS_OK;
}
