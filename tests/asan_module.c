/* Test data: a TCP module with a real memory bug, built under AddressSanitizer by
 * tests/test_target_deaths.py. It answers the probe PROBE with ANSWER and every other request
 * with REFUSED (the test passes all three, and the end marker END, built from spec/tcp_module.py),
 * after copying each of the request's fields into a 16-byte buffer, as the vendor's server
 * keeps its tokens: a field of 16 characters or more overflows it.
 *
 *   asan_module PORT
 */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <unistd.h>

#define MAX_CLIENTS 32

static int count_fields(const char *request)
{
    int n = 0;
    char copy[4096];
    snprintf(copy, sizeof copy, "%s", request);
    for (char *field = strtok(copy, ","); field; field = strtok(NULL, ",")) {
        char token[16];
        strcpy(token, field); /* THE BUG: no bound on the field's length */
        n += token[0] != 0;
    }
    return n;
}

static void answer(int fd, const char *request)
{
    const char *reply = strcmp(request, PROBE) == 0 ? ANSWER : REFUSED;
    if (count_fields(request) > 0)
        (void)!write(fd, reply, strlen(reply));
}

int main(int argc, char **argv)
{
    static char pending[MAX_CLIENTS][8192];
    int clients[MAX_CLIENTS], used[MAX_CLIENTS] = {0}, one = 1;
    struct sockaddr_in at = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    int listener = socket(AF_INET, SOCK_STREAM, 0);

    signal(SIGPIPE, SIG_IGN);
    at.sin_port = htons(argc > 1 ? atoi(argv[1]) : 5100);
    setsockopt(listener, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (bind(listener, (struct sockaddr *)&at, sizeof at) || listen(listener, 64)) {
        perror("listen");
        return 2;
    }
    for (int i = 0; i < MAX_CLIENTS; i++)
        clients[i] = -1;
    for (;;) {
        fd_set ready;
        int top = listener;
        FD_ZERO(&ready);
        FD_SET(listener, &ready);
        for (int i = 0; i < MAX_CLIENTS; i++)
            if (clients[i] >= 0) {
                FD_SET(clients[i], &ready);
                top = clients[i] > top ? clients[i] : top;
            }
        if (select(top + 1, &ready, NULL, NULL, NULL) < 0)
            continue;
        if (FD_ISSET(listener, &ready)) {
            int fd = accept(listener, NULL, NULL);
            for (int i = 0; fd >= 0 && i < MAX_CLIENTS; i++)
                if (clients[i] < 0) {
                    clients[i] = fd;
                    used[i] = 0;
                    fd = -1;
                }
            if (fd >= 0)
                close(fd);
        }
        for (int i = 0; i < MAX_CLIENTS; i++) {
            if (clients[i] < 0 || !FD_ISSET(clients[i], &ready))
                continue;
            int room = (int)sizeof pending[i] - used[i] - 1;
            int n = room > 0 ? (int)read(clients[i], pending[i] + used[i], room) : 0;
            if (n <= 0) {
                close(clients[i]);
                clients[i] = -1;
                continue;
            }
            used[i] += n;
            pending[i][used[i]] = 0;
            char *end;
            while ((end = strstr(pending[i], END))) {
                end += strlen(END);
                char request[8192];
                memcpy(request, pending[i], end - pending[i]);
                request[end - pending[i]] = 0;
                answer(clients[i], request);
                used[i] -= (int)(end - pending[i]);
                memmove(pending[i], end, used[i] + 1);
            }
        }
    }
}
