/* A plugin that never returns from execute, as a plugin stuck in a
 * planner might. The isolated conformance runner must kill it and go on. */
#define _POSIX_C_SOURCE 200809L
#include <unistd.h>

#include "common.h"

DESCRIBE_NAMED("hangs")

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    (void)request;
    (void)out;
    /* volatile: the compiler may not prove the loop endless, nor drop it. */
    static volatile int stuck = 1;
    while (stuck) {
        pause();
    }
    return PVLA_STATUS_INTERNAL;
}
