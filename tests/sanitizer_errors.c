/* Test data: one real error per mode, for tests/test_target_deaths.py to read the reports of.
 *   sanitizer_errors ubsan|leak|use-after-free */
#include <limits.h>
#include <stdlib.h>
#include <string.h>

static int add(int a, int b) { return a + b; }                 /* UBSAN_LINE */

int main(int argc, char **argv)
{
    const char *mode = argc > 1 ? argv[1] : "";
    if (!strcmp(mode, "ubsan"))
        return add(INT_MAX, argc) > 0 ? 0 : 1;
    if (!strcmp(mode, "leak")) {
        char *p = malloc(64);                                  /* LEAK_LINE */
        p[0] = 1;
        p = NULL;
        return 0;
    }
    if (!strcmp(mode, "use-after-free")) {
        char *p = malloc(64);
        free(p);
        return p[3];                                           /* UAF_LINE */
    }
    return 0;
}
