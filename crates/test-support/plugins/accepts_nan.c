/* A plugin that forgets to check its targets: it answers done for any
 * request, NaN included. The host must refuse NaN before it gets here, and
 * the conformance suite must flag it. */
#include "common.h"

DESCRIBE_NAMED("accepts-nan")

EXECUTE_ANSWERS("{\"commands\":[],\"done\":true,\"timings\":{\"planning_s\":0,\"execution_s\":0}}")
