/* Correct host in C: the port in raw mode with termios VMIN = 0, VTIME = 2 (each read returns
 * what came within 0.2 s), each answer read whole before the next request.
 *
 * Test data, not product code: it is handed its requests by the test (built by the grammar)
 * as arguments HEX:MODE, where MODE says how to cut the answer: E (up to the ETX, then the
 * LRC), F<n> (n bytes when FLAG is '0'), B (a binary answer, counted by NUM). Whatever the mode,
 * an answer whose FLAG is not the success one is cut at its ETX.
 *
 *   termios_host PORT HEX:MODE ...     exit 0: every answer came whole; 1: one did not */
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

static int fd;

static int read_n(unsigned char *buf, int n) {  /* n bytes, or -1 after 5 s of nothing */
    int got = 0, idle = 0;
    while (got < n) {
        ssize_t r = read(fd, buf + got, n - got);  /* VMIN 0, VTIME 2: returns within 0.2 s */
        if (r < 0) return -1;
        if (r == 0) { if (++idle > 25) return -1; continue; }
        idle = 0;
        got += r;
    }
    return got;
}

static int answer(const char *mode) {
    unsigned char buf[8192];
    if (read_n(buf, 2) < 0) return -1;
    if (buf[1] < 0x30) {                             /* binary: NUM_H NUM_L data ETX LRC */
        if (read_n(buf + 2, 1) < 0) return -1;
        int num = (buf[1] << 8) | buf[2];
        return read_n(buf + 3, num + 2) < 0 ? -1 : 0;
    }
    if (mode[0] == 'F' && buf[1] == 0x30) {           /* fixed length (may hold 0x03) */
        int n = atoi(mode + 1);
        return read_n(buf + 2, n - 2) < 0 ? -1 : 0;
    }
    int i = 2;                                       /* up to the ETX, then the LRC */
    if (buf[1] != 0x03)
        do { if (read_n(buf + i, 1) < 0) return -1; } while (buf[i++] != 0x03);
    return read_n(buf + i, 1) < 0 ? -1 : 0;
}

int main(int argc, char **argv) {
    if (argc < 2) { fprintf(stderr, "usage: termios_host PORT HEX:MODE ...\n"); return 2; }
    fd = open(argv[1], O_RDWR | O_NOCTTY);
    if (fd < 0) { perror(argv[1]); return 2; }
    struct termios t;
    tcgetattr(fd, &t);
    cfmakeraw(&t);
    cfsetispeed(&t, B115200);
    cfsetospeed(&t, B115200);
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 2;
    tcsetattr(fd, TCSANOW, &t);
    tcflush(fd, TCIFLUSH);
    for (int a = 2; a < argc; a++) {
        unsigned char req[512];
        const char *hex = argv[a], *colon = strchr(hex, ':');
        int n = 0;
        for (const char *p = hex; p + 1 < colon && n < (int)sizeof req; p += 2) {
            unsigned v;
            sscanf(p, "%2x", &v);
            req[n++] = (unsigned char)v;
        }
        if (write(fd, req, n) != n) { perror("write"); return 1; }
        if (answer(colon + 1) < 0) { fprintf(stderr, "host: request %d: no whole answer\n", a - 1); return 1; }
    }
    close(fd);
    return 0;
}
