/* The reset vector: C, because C++ may not call main. */
int main(void);
void planecal_port_startup(void);
void planecal_port_exit(int code) __attribute__((noreturn));
void planecal_reset_handler(void);

void planecal_reset_handler(void) {
  planecal_port_startup();
  planecal_port_exit(main());
}
