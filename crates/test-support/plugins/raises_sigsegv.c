/* A plugin that raises SIGSEGV itself in execute and, should the signal be
 * swallowed, goes on to answer as if nothing happened: a host that lets the
 * first SIGSEGV pass would score this call as a valid step. */
#include <signal.h>

#include "common.h"

DESCRIBE_NAMED("raises-sigsegv")

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    (void)request;
    raise(SIGSEGV);
    *out = copy_string("{\"commands\":[],\"done\":true,\"failure\":null,"
                       "\"timings\":{\"planning_s\":0.0,\"execution_s\":0.0}}");
    return PVLA_STATUS_OK;
}
