/* A plugin that speaks ABI v2 but describes itself with another JSON
 * schema version. The host must refuse it, naming both versions. */
#include "common.h"

static int32_t plugin_describe(void *executor, char **out) {
    (void)executor;
    *out = copy_string("{\"name\":\"wrong-schema\",\"version\":\"0.1.0\",\"schema_version\":1,"
                       "\"kind\":\"planner\",\"slots\":[{\"slot\":\"pick\",\"kind\":\"point\"}],"
                       "\"commands\":[]}");
    return PVLA_STATUS_OK;
}

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    (void)request;
    *out = copy_string("{\"done\":true}");
    return PVLA_STATUS_OK;
}
