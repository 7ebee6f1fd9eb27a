/* A plugin that crashes the process on every execute, as a plugin with a
 * memory bug might. The isolated conformance runner must report it. */
#include "common.h"

DESCRIBE_NAMED("crashes")

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    (void)request;
    (void)out;
    abort();
}
